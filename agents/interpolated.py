"""The base policy from the pool of optima: TVLQR around a nominal interpolated across scenarios.

For a scenario θ (its ``pool.unit`` coordinates) the nominal states x(θ)_k, actions a(θ)_k and
gains K(θ)_k of every env step k are a weighted sum of the nearest pool points' (``weights``:
the local linear fit of the ``k`` nearest, weights 1/d², a light ridge on the slopes, so that
a quantity that varies linearly across the ranges is carried exactly; at a pool point the point
alone). The states are summed in coordinates relative to their scenario (``relative_states``:
the speeds over the start speed; the lash scaled to the default's gap inside it and moved by
the half gap's change in contact; the shaft's twist over the start speed's ratio like the
speeds; the gains by the map's Jacobian), so that a neighbour's shift is carried over at this
scenario's speeds and lash. The action is that of TVLQR around the interpolated nominal,
a = clip(a(θ)_k - K(θ)_k (r(x) - x(θ)_k), -1, 1), with x the env's dynamic states and applied
controls (``baselines.tvlqr.state_of``) and r the relative map. On the fixed schedule every
scenario's step k lies in the same phase, so the nominals line up step by step.

``PoolPolicy`` is the policy of one ``GearshiftEnv`` (it interpolates a scenario's whole nominal
at the shift's start); ``BatchedPoolPolicy`` gives the actions of every env of a
``GearshiftVectorEnv`` in arrays (it keeps the neighbours and their weights per env and
interpolates one step at a time).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

import gearshift_env  # noqa: F401  (registers the ids)
from baselines.tvlqr import state_of
from gearshift_env.env import RANDOM_RANGES
from gearshift_env.model import state as S
from gearshift_env.model.params import Params
from gearshift_env.model.phases import Phase
from gearshift_env.model.scenario import NUMERIC_FIELDS, Scenario, scenario_of
from gearshift_env.observation import action_of, control_box
from gearshift_env.steady import shift_boundary

from .pool_data import FIELDS, Pool, unit

# the points in the fit: the nearest alone (with 4 or 12, a local linear fit of 5 unknowns per
# quantity, the pool's leave-one-out completed 98 and 91 % against 100 %; docs/teacher.md)
NEIGHBOURS = 1
FEEDBACK = 1.0  # the share of TVLQR's gains applied
# the distance's weight per ``FIELDS`` coordinate (m_veh, grade, backlash_deg, w_e0): equal,
# as the shipped residual agents learned on it (1 : 1.5 : 1 : 1.5 did a little better on the
# pool's leave-one-out, median gap +34 % against +46 %; benchmarks/base_variants.py,
# docs/teacher.md)
METRIC = (1.0, 1.0, 1.0, 1.0)
RIDGE = 1e-3  # on the slopes, relative to their normal matrix's mean diagonal
_AT_POINT = 1e-9  # a query this close (unit coordinates) to a point is that point
_COLUMNS = [NUMERIC_FIELDS.index(f) for f in FIELDS]
_LO = np.array([RANDOM_RANGES[f][0] for f in FIELDS])
_SPAN = np.array([RANDOM_RANGES[f][1] - RANDOM_RANGES[f][0] for f in FIELDS])


def weights(
    coords: np.ndarray, query: np.ndarray, k: int = NEIGHBOURS
) -> tuple[np.ndarray, np.ndarray]:
    """The points and their weights (summing to one) that interpolate at ``query``."""
    d = np.linalg.norm(coords - query, axis=1)
    nearest = int(np.argmin(d))
    if d[nearest] < _AT_POINT:
        return np.array([nearest]), np.array([1.0])
    idx = np.argsort(d)[: min(k, len(d))]
    w = 1.0 / d[idx] ** 2
    if len(idx) <= coords.shape[1]:  # too few for a fit: inverse-distance weights
        return idx, w / w.sum()
    design = np.column_stack([np.ones(len(idx)), coords[idx] - query])
    normal = design.T @ (w[:, None] * design)
    dim = coords.shape[1]
    normal[1:, 1:] += RIDGE * np.trace(normal[1:, 1:]) / dim * np.eye(dim)
    coef = np.linalg.solve(normal, design.T * w)[0]  # the fit's value at the query
    return idx, coef


_REF = Scenario()  # the relative coordinates are the default shift's


def relative_states(x: np.ndarray, ratio: Any, half: Any, half0: float) -> np.ndarray:
    """States and controls x (..., 12) relative to a scenario whose start speed is ``ratio``
    times the default's and whose half gap is ``half`` (the default's ``half0``), as they
    would read in the default shift: the engine, transmission and wheel speeds over
    ``ratio``; the lash inside the gap scaled to the default's gap, in contact moved by the
    change of the half gap; the shaft's twist theta_tw - theta_bl (its torque, eq. 12) over
    ``ratio`` like the speeds, since at the gear's release it holds the free transmission's
    drag, which goes with its speed (a twist kept as it is releases the gear with a torque
    step: J 212 instead of 21 at a start speed 2 % above the default's; docs/teacher.md).
    ``ratio`` and ``half`` are scalars or one per row of x."""
    ratio, half = np.asarray(ratio, float), np.asarray(half, float)
    out = np.array(x, float)
    out[..., [S.W_E, S.W_TR, S.W_W]] /= ratio[..., None]
    th = out[..., S.TH_BL]
    inside = np.abs(th) <= half
    moved = np.where(inside, th * half0 / half, th - np.sign(th) * (half - half0))
    out[..., S.TH_TW] = moved + (out[..., S.TH_TW] - th) / ratio
    out[..., S.TH_BL] = moved
    return out


def relative_jacobian(x: np.ndarray, ratio: float, half: float, half0: float) -> np.ndarray:
    """d relative_states(x) / dx (..., 12, 12) (of one scenario)."""
    jac = np.broadcast_to(np.eye(S.N_X + S.N_U), (*x.shape[:-1], S.N_X + S.N_U, S.N_X + S.N_U))
    jac = jac.copy()
    for i in (S.W_E, S.W_TR, S.W_W, S.TH_TW):
        jac[..., i, i] = 1.0 / ratio
    slope = np.where(np.abs(x[..., S.TH_BL]) <= half, half0 / half, 1.0)
    jac[..., S.TH_BL, S.TH_BL] = slope
    jac[..., S.TH_TW, S.TH_BL] = slope - 1.0 / ratio
    return jac


def scale_of(sc: Scenario | None, p: Params | None = None) -> tuple[float, float, float]:
    """``relative_states``'s (ratio, half, half0) for a scenario (None: the identity)."""
    p = p or Params()
    half0 = _REF.beta(p) / 2.0
    if sc is None:
        return 1.0, half0, half0
    return sc.w_e0 / _REF.w_e0, sc.beta(p) / 2.0, half0


@functools.lru_cache(maxsize=4096)
def target_of(sc: Scenario, relative: bool = True) -> np.ndarray:
    """A scenario's target steady state (``steady.shift_boundary``, default parameters) in
    its relative states (or as they are; 12), then its action (3). Read-only."""
    p = Params()
    steady = shift_boundary(p, sc).target
    x = relative_states(np.r_[steady.z[: S.N_X], steady.u], *scale_of(sc if relative else None, p))
    out = np.r_[x, action_of(steady.u, control_box(p))]
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Interpolated:
    """One scenario's interpolated nominal and gains in ``relative_states``
    coordinates (those of ``scale``), and TVLQR around them."""

    x: np.ndarray  # (K + 1, 12)
    action: np.ndarray  # (K, 3)
    gains: np.ndarray  # (K, 3, 12)
    scale: tuple[float, float, float] = scale_of(None)  # ``scale_of``: the identity

    def label(self, k: int, x: np.ndarray) -> np.ndarray:
        """The action at env step ``k`` for the state ``x`` (``state_of``)."""
        k = min(k, len(self.action) - 1)
        a = self.action[k] - self.gains[k] @ (relative_states(x, *self.scale) - self.x[k])
        return np.clip(a, -1.0, 1.0).astype(np.float32)


class Interpolator:
    """A pool's nominals and gains in coordinates relative to their scenarios (``relative``;
    else as they are), and their weighted sums; ``feedback`` scales the gains (1: TVLQR's);
    ``metric`` weighs the ``unit`` coordinates in the distance to the points.

    With ``target``, a scenario's nominal is moved over the acceleration phase, linearly from
    nothing at its start to all at the shift's end, by the difference between the scenario's
    own target steady state ([P] eq. 28: the wheel back at its start speed in the new gear,
    every rate zero) and the neighbours': states, applied controls and actions. A neighbour
    ends at its own target; without the move, TVLQR holds the scenario at that one, whose road
    load is not this scenario's, and misses the final conditions."""

    def __init__(
        self,
        pool: Pool,
        k: int = NEIGHBOURS,
        feedback: float = FEEDBACK,
        relative: bool = True,
        metric: tuple[float, ...] = METRIC,
        target: bool = True,
    ) -> None:
        if not (k >= 1 and feedback >= 0.0):
            raise ValueError(f"invalid k = {k} or feedback = {feedback}: k >= 1, feedback >= 0")
        if len(metric) != len(FIELDS) or not all(m > 0.0 and np.isfinite(m) for m in metric):
            raise ValueError(f"invalid metric = {metric}: {len(FIELDS)} finite weights > 0")
        self.pool, self.k, self.relative = pool, k, relative
        self.metric = np.array(metric, float)
        xs, gains = [], []
        for sc, x, g in zip(pool.scenarios, pool.x, pool.gains, strict=True):
            s = self.scale_of(sc)
            xs.append(relative_states(x, *s))
            inverse = np.linalg.inv(relative_jacobian(x[:-1], *s))
            gains.append(feedback * np.einsum("kab,kbc->kac", g.astype(np.float64), inverse))
        self.x, self.gains = np.array(xs), np.array(gains)
        steps = len(pool.phase)
        first = int(np.argmax(np.asarray(pool.phase) == int(Phase.ACCEL)))
        self.ramp = np.clip((np.arange(steps + 1) - first) / (steps - first), 0.0, 1.0)
        self.targets = np.array([self._target(sc) for sc in pool.scenarios]) if target else None

    def _target(self, sc: Scenario) -> np.ndarray:
        """``target_of`` the scenario in this interpolator's coordinates."""
        return target_of(sc, self.relative)

    def offset(self, scenario: Scenario, idx: np.ndarray, coef: np.ndarray) -> np.ndarray:
        """The move of the end (15: relative states, then actions): the scenario's target
        less the neighbours' weighted one (zero without ``target``)."""
        if self.targets is None:
            return np.zeros(S.N_X + 2 * S.N_U)
        return self._target(scenario) - coef @ self.targets[idx]

    def scale_of(self, sc: Scenario) -> tuple[float, float, float]:
        """``scale_of`` the scenario (the identity where not ``relative``)."""
        return scale_of(sc if self.relative else None)

    def weights(self, coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``weights`` at ``unit`` coordinates (in the ``metric``'s distance)."""
        return weights(self.pool.coords * self.metric, coords * self.metric, self.k)

    def nominal(self, scenario: Scenario) -> Interpolated:
        """A scenario's whole interpolated nominal."""
        idx, coef = self.weights(unit(scenario))
        move = self.ramp[:, None] * self.offset(scenario, idx, coef)
        return Interpolated(
            np.tensordot(coef, self.x[idx], axes=1) + move[:, : S.N_X + S.N_U],
            np.tensordot(coef, self.pool.action[idx], axes=1) + move[:-1, S.N_X + S.N_U :],
            np.tensordot(coef, self.gains[idx], axes=1),
            self.scale_of(scenario),
        )

    def at(
        self, idx: np.ndarray, coef: np.ndarray, step: np.ndarray, offset: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The nominal relative states (N, 12), actions (N, 3) and relative gains (N, 3, 12)
        of N scenarios at their steps, from their neighbours ``idx`` (N, k), weights and
        ``offset`` moves (N, 15)."""
        at = (idx, step[:, None])
        move = self.ramp[step][:, None] * offset
        x = np.einsum("nj,njd->nd", coef, self.x[at]) + move[:, : S.N_X + S.N_U]
        a = np.einsum("nj,njd->nd", coef, self.pool.action[at]) + move[:, S.N_X + S.N_U :]
        gains = np.einsum("nj,njab->nab", coef, self.gains[at])
        return x, a, gains


def interpolate(pool: Pool, scenario: Scenario, k: int = NEIGHBOURS) -> Interpolated:
    """A scenario's whole interpolated nominal (``Interpolator(pool, k).nominal``)."""
    return Interpolator(pool, k).nominal(scenario)


class PoolPolicy:
    """The base policy in one ``GearshiftEnv`` (``action = policy(info)``, once per step)."""

    def __init__(self, env: Any, pool: Pool | Interpolator, k: int = NEIGHBOURS) -> None:
        self.env = env
        self.interpolator = pool if isinstance(pool, Interpolator) else Interpolator(pool, k)
        self.nominal: Interpolated | None = None
        self.k = 0

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        if info["time"] == 0.0 or self.nominal is None:  # a new shift: its scenario's nominal
            self.nominal = self.interpolator.nominal(self.env.unwrapped.sim.scenario)
            self.k = 0
        a = self.nominal.label(self.k, state_of(info))
        self.k += 1
        return a


def batched_state(info: dict[str, Any]) -> np.ndarray:
    """``state_of`` for every env of a batched env's ``info``: (N, 12)."""
    z = [info["state"][name] for name in S.STATE_NAMES]
    u = [info["controls"][name] for name in S.CONTROL_NAMES]
    return np.column_stack(z + u)


class BatchedPoolPolicy:
    """The base policy of every env of a ``GearshiftVectorEnv``, in arrays (``actions =
    policy(info)``, shape (N, 3)); each env's neighbours and weights are found again when its
    scenario changes."""

    def __init__(self, venv: Any, pool: Pool | Interpolator, k: int = NEIGHBOURS) -> None:
        self.venv = venv
        self.interpolator = pool if isinstance(pool, Interpolator) else Interpolator(pool, k)
        pool = self.interpolator.pool
        n, fit = venv.num_envs, min(self.interpolator.k, len(pool))
        self.idx = np.zeros((n, fit), np.int64)
        self.coef = np.zeros((n, fit))
        self.scale = np.tile(scale_of(None), (n, 1))  # ``scale_of`` per env
        self.offset = np.zeros((n, S.N_X + 2 * S.N_U))  # ``Interpolator.offset`` per env
        self.rows = np.full((n, len(NUMERIC_FIELDS)), np.nan)  # the scenarios they were found for
        self.last = len(pool.phase) - 1
        self.form = venv.template.base_scenario.form

    def _refit(self, scenarios: np.ndarray) -> None:
        changed = np.flatnonzero(np.any(scenarios != self.rows, axis=1))
        for i in changed:
            idx, coef = self.interpolator.weights((scenarios[i, _COLUMNS] - _LO) / _SPAN)
            self.idx[i], self.coef[i] = idx[0], 0.0
            self.idx[i, : len(idx)], self.coef[i, : len(idx)] = idx, coef
            sc = scenario_of(scenarios[i].tolist(), self.form)
            self.scale[i] = self.interpolator.scale_of(sc)
            self.offset[i] = self.interpolator.offset(sc, idx, coef)
            self.rows[i] = scenarios[i]

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        self._refit(np.asarray(self.venv.scenarios))
        step = np.clip(np.rint(info["time"] / self.venv.dt).astype(np.int64), 0, self.last)
        x_nom, a_nom, gains = self.interpolator.at(self.idx, self.coef, step, self.offset)
        ratio, half, half0 = self.scale.T
        x = relative_states(batched_state(info), ratio, half, float(half0[0]))
        a = a_nom - np.einsum("nab,nb->na", gains, x - x_nom)
        return np.clip(a, -1.0, 1.0).astype(np.float32)


def run_base(env: Any, pool: Pool | Interpolator, k: int = NEIGHBOURS) -> dict[str, Any]:
    """One shift of ``PoolPolicy`` in ``env``; the env's summary of it."""
    policy = PoolPolicy(env, pool, k)
    _, info = env.reset(seed=0)
    while True:
        _, _, terminated, truncated, info = env.step(policy(info))
        if terminated or truncated:
            return dict(info["shift"])


def leave_one_out(pool: Pool, **interpolator: Any) -> list[dict[str, Any]]:
    """Per pool point: the base policy from the other points (``Interpolator`` with these
    options), in the point's env, against the point's J*; and how far the interpolated J* and
    actions lie from the point's own."""
    import dataclasses

    import gymnasium as gym

    rows = []
    for i, (name, sc) in enumerate(zip(pool.names, pool.scenarios, strict=True)):
        others = pool.without([j for j in range(len(pool)) if j != i])
        env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(sc))
        base = Interpolator(others, **interpolator)
        shift = run_base(env, base)
        idx, coef = base.weights(pool.coords[i])
        action = np.tensordot(coef, others.action[idx], axes=1)
        spread = np.linalg.norm(pool.action[i] - pool.action[i].mean(axis=0))
        rows.append(
            {
                "name": name,
                "jstar": float(pool.objective[i]),
                "J": float(shift["J"]),
                "success": bool(shift["success"]),
                "gap": float(shift["J"] / pool.objective[i] - 1.0),
                "jstar_interpolated": float(coef @ others.objective[idx]),
                "action_error": float(np.linalg.norm(action - pool.action[i]) / spread),
            }
        )
    return rows


__all__ = [
    "METRIC",
    "NEIGHBOURS",
    "BatchedPoolPolicy",
    "Interpolated",
    "Interpolator",
    "PoolPolicy",
    "batched_state",
    "interpolate",
    "leave_one_out",
    "relative_jacobian",
    "relative_states",
    "run_base",
    "scale_of",
    "target_of",
    "weights",
]
