"""A gearshift scenario: its family, the gear pair, start speed, vehicle mass, grade, backlash.

Three shift families share one model ([P] section 1: the method serves down-shifts too):

* ``"upshift"``: an up-shift under traction (the paper's shift; the lash on its drive side);
* ``"downshift"``: a down-shift under traction (the engine sped up to the new gear in phase 2);
* ``"coasting-upshift"``: an up-shift while coasting downhill (the vehicle drives the engine,
  the lash on its coast side, crossed the other way).
"""

from __future__ import annotations

import dataclasses
import numbers
from dataclasses import dataclass
from typing import Any

from .params import PI, Params

# the physical ranges of a scenario's numbers, enforced by ``validate_scenario``; each valid
# interval (lo, hi] or [lo, hi]. Positive means physical and representable: the lower ends are
# bounded away from 0 where the model divides by the number (a ratio of 5e-324 is a division
# by zero, not a truck)
RANGES = {
    "i_g1": (0.1, 20.0, "[]"),  # gear ratios: an overdrive is ~0.7, a crawler gear ~15
    "i_g2": (0.1, 20.0, "[]"),
    "w_e0": (0.0, 300.0, "(]"),  # the engine speed [rad/s] (~2900 rpm; the steady start
    # refuses one below what the engine can hold)
    "m_veh": (1_000.0, 100_000.0, "[]"),  # the mass [kg]: a tonne to a road train
    "grade": (-0.2, 0.2, "[]"),  # the road's slope [rad]; 0 is a level road
    "backlash_deg": (0.01, 90.0, "[]"),  # the lash [deg]: a hundredth of a degree and up
}

FAMILIES = ("upshift", "downshift", "coasting-upshift")


def is_real(x: Any) -> bool:
    """A real number (NumPy's scalars too), not a boolean."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def as_float(x: Any) -> float:
    """A real number as a Python float at the value it prints: a single-precision NumPy
    float is taken as written (``np.float32(0.031)`` is 0.031, not 0.0309999995)."""
    if type(x) in (int, float):
        return float(x)
    try:
        return float(str(x))
    except ValueError:
        return float(x)


@dataclass(frozen=True, slots=True)
class Form:
    """What a scenario fixes in the compiled functions (env kernel, OCP): not numbers."""

    family: str = "upshift"
    backlash_side: str = "crank"

    @property
    def drive(self) -> float:
        """+1 in traction (the lash at +beta/2), -1 coasting (at -beta/2)."""
        return -1.0 if self.family == "coasting-upshift" else 1.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    """One shift to solve or to drive (the defaults: the 20 km/h up-shift of docs/parameters.md;
    ``family_default`` gives each family's).

    ``backlash_deg`` is the lash size in degrees on the side named by ``backlash_side``:
    ``"crank"`` (default, docs/model.md: referred to the wheel side by i_g2 i_fd) or
    ``"wheel"`` (option A: the value of [P] Fig. 4 used directly as beta).
    """

    i_g1: float = 5.5857  # -, gear before the shift
    i_g2: float = 4.3982  # -, gear after the shift (an up-shift: i_g2 < i_g1)
    w_e0: float = 146.6246256369727  # rad/s, engine speed before the shift
    m_veh: float = 40_000.0  # kg
    grade: float = 0.0  # rad, road slope (positive uphill)
    backlash_deg: float = 20.0  # deg
    backlash_side: str = "crank"  # "crank" or "wheel"
    family: str = "upshift"  # one of FAMILIES

    def __post_init__(self) -> None:
        for name in RANGES:  # NumPy's scalars and ints as Python floats; booleans left to refuse
            value = getattr(self, name)
            if is_real(value):
                object.__setattr__(self, name, as_float(value))

    @property
    def form(self) -> Form:
        """The fields the compiled functions are built for."""
        return Form(self.family, self.backlash_side)

    @property
    def drive(self) -> float:
        """+1 in traction, -1 coasting: the side of the lash the driveshaft torque holds."""
        return self.form.drive

    def beta(self, p: Params) -> float:
        """Full backlash size beta on the wheel side [rad]; contacts at +-beta/2."""
        beta = self.backlash_deg * PI / 180.0
        return beta if self.backlash_side == "wheel" else beta / (self.i_g2 * p.driveline.i_fd)

    def w_w0(self, p: Params) -> float:
        """Wheel speed before (and after) the shift [rad/s]: omega_e0 / (i_fd i_g1)."""
        return self.w_e0 / (self.i_g1 * p.driveline.i_fd)

    def w_e_final(self) -> float:
        """Engine speed after the shift [rad/s]: omega_e0 i_g2 / i_g1."""
        return self.w_e0 * self.i_g2 / self.i_g1

    def j_veh(self, p: Params) -> float:
        """Equivalent wheel inertia J_w + m_veh r_w^2 (denominator of eqs. 15, 21)."""
        return p.vehicle.j_w + self.m_veh * p.vehicle.r_w**2


# The numbers of a scenario, in the order the compiled functions (env kernel, OCP) take them.
NUMERIC_FIELDS = ("i_g1", "i_g2", "w_e0", "m_veh", "grade", "backlash_deg")


def scenario_numbers(sc: Scenario) -> list[float]:
    """The scenario's numbers in ``NUMERIC_FIELDS`` order."""
    return [float(getattr(sc, k)) for k in NUMERIC_FIELDS]


def scenario_of(values: Any, form: Form) -> Scenario:
    """A scenario whose numbers are ``values[i]`` (symbols of a compiled function; unchecked)."""
    numbers = {k: values[i] for i, k in enumerate(NUMERIC_FIELDS)}
    return Scenario(**numbers, backlash_side=form.backlash_side, family=form.family)


_W_E0_UP = 146.6246256369727  # rad/s, 20 km/h in gear 5.5857 (the paper's shift)

_FAMILY_DEFAULTS = {
    "upshift": Scenario(),
    # the reverse shift at the same 20 km/h: 4.3982 -> 5.5857
    "downshift": Scenario(
        family="downshift", i_g1=4.3982, i_g2=5.5857, w_e0=_W_E0_UP * 4.3982 / 5.5857
    ),
    # the paper's shift coasting down a 3.1 % slope: the vehicle pushes the engine, which holds
    # it on 4 mg/cycle (its drag at zero fuel holds down to -3.23 % in the new gear)
    "coasting-upshift": Scenario(family="coasting-upshift", grade=-0.031),
}


def family_default(family: str) -> Scenario:
    """The default scenario of a shift family."""
    if not isinstance(family, str) or family not in _FAMILY_DEFAULTS:
        raise ValueError(f"invalid scenario family = {family!r}: one of {list(FAMILIES)}")
    return _FAMILY_DEFAULTS[family]


def validate_scenario(s: Scenario) -> Scenario:
    """Raise ``ValueError`` naming the field if ``s`` is not a valid scenario of its family.

    The side of the road load (traction or coasting) needs the vehicle parameters; it is
    checked with the steady start (``gearshift_env.steady``).
    """

    def bad(name: str, why: str) -> None:
        raise ValueError(f"invalid scenario {name} = {getattr(s, name)!r}: {why}")

    for name, (lo, hi, ends) in RANGES.items():
        value = getattr(s, name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            bad(name, "must be a number")
        if not (lo <= value if ends[0] == "[" else lo < value) or not value <= hi:
            bad(name, f"must be in {ends[0]}{lo:g}, {hi:g}{ends[1]}")
    if s.family not in FAMILIES:
        bad("family", f"must be one of {list(FAMILIES)}")
    if s.family == "downshift" and not s.i_g2 > s.i_g1:
        bad("i_g2", f"a down-shift needs i_g2 > i_g1 = {s.i_g1}")
    if s.family != "downshift" and not s.i_g2 < s.i_g1:
        bad("i_g2", f"an up-shift (family {s.family!r}) needs i_g2 < i_g1 = {s.i_g1}")
    if s.backlash_side not in ("crank", "wheel"):
        bad("backlash_side", "must be 'crank' or 'wheel'")
    return s


def scenario_from(spec: Scenario | dict[str, Any] | None, base: Scenario | None = None) -> Scenario:
    """Build a validated scenario from a dict of field overrides (unknown keys raise).

    A ``"family"`` key other than the base's starts from that family's default scenario.
    """
    base = base or Scenario()
    if isinstance(spec, dict) and spec.get("family", base.family) != base.family:
        base = family_default(spec["family"])
    if spec is None:
        return validate_scenario(base)
    if isinstance(spec, Scenario):
        return validate_scenario(spec)
    if not isinstance(spec, dict):
        raise ValueError(
            f"invalid scenario: a Scenario or a dict of its fields, got {type(spec).__name__}"
        )
    known = set(Scenario.__dataclass_fields__)
    unknown = set(spec) - known
    if unknown:
        raise ValueError(f"unknown scenario keys {sorted(unknown)}; known: {sorted(known)}")
    return validate_scenario(dataclasses.replace(base, **spec))
