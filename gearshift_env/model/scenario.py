"""A gearshift scenario: the gear pair, start speed, vehicle mass, road grade, backlash size."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .params import PI, Params


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    """One up-shift to solve or to drive (the defaults: the 20 km/h shift of docs/parameters.md).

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


def scenario_of(values: Any, side: str) -> Scenario:
    """A scenario whose numbers are ``values[i]`` (symbols of a compiled function; unchecked)."""
    return Scenario(**{k: values[i] for i, k in enumerate(NUMERIC_FIELDS)}, backlash_side=side)


def validate_scenario(s: Scenario) -> Scenario:
    """Raise ``ValueError`` naming the field if ``s`` is not a valid up-shift scenario."""

    def bad(name: str, why: str) -> None:
        raise ValueError(f"invalid scenario {name} = {getattr(s, name)!r}: {why}")

    for name in ("i_g1", "i_g2", "w_e0", "m_veh", "backlash_deg"):
        value = getattr(s, name)
        if not isinstance(value, int | float) or not value > 0 or value == float("inf"):
            bad(name, "must be a finite number > 0")
    if not s.i_g2 < s.i_g1:
        bad("i_g2", f"an up-shift needs i_g2 < i_g1 = {s.i_g1}")
    if not isinstance(s.grade, int | float) or not -0.2 <= s.grade <= 0.2:
        bad("grade", "must be a slope in [-0.2, 0.2] rad")
    if s.backlash_side not in ("crank", "wheel"):
        bad("backlash_side", "must be 'crank' or 'wheel'")
    return s


def scenario_from(spec: Scenario | dict[str, Any] | None, base: Scenario | None = None) -> Scenario:
    """Build a validated scenario from a dict of field overrides (unknown keys raise)."""
    base = base or Scenario()
    if spec is None:
        return validate_scenario(base)
    if isinstance(spec, Scenario):
        return validate_scenario(spec)
    if not isinstance(spec, dict):
        raise TypeError(f"scenario must be a Scenario or a dict, got {type(spec).__name__}")
    known = set(Scenario.__dataclass_fields__)
    unknown = set(spec) - known
    if unknown:
        raise ValueError(f"unknown scenario keys {sorted(unknown)}; known: {sorted(known)}")
    import dataclasses

    return validate_scenario(dataclasses.replace(base, **spec))
