"""The pool of optima as data: its entries read, checked and stacked into arrays (``Pool``).

An entry (``agents.pool`` writes them) is one point of the training range: its scenario, the
J* problem's optimum there and how it was found (JSON), and the optimum's replay in its env as
arrays: the phase of each env step, the nominal states ``x`` before each step, the actions and
the TVLQR gains (``baselines.tvlqr``, ``TEACHER``). Entries are keyed by what determines the
optimum (parameters, scenario, options, schedule, solver) and the gains; one made by other
code is found out by its replay (``check_replays``), a damaged one by its checksum.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import gearshift_env  # noqa: F401  (registers the ids)
from baselines.jstar import jstar_options
from baselines.solves import problem_key
from gearshift_env.env import RANDOM_RANGES
from gearshift_env.infra.codekey import ROOT
from gearshift_env.infra.files import Store
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PHASES, Phase, rhs
from gearshift_env.model.scenario import Scenario
from gearshift_env.model.state import N_X
from gearshift_env.ops import FLOAT

FIELDS = tuple(RANDOM_RANGES)  # a point's coordinates: m_veh, grade, backlash_deg, w_e0
ENTRY = "point"  # entry names: point-NAME-KEY.npz
# the entries' gains: TVLQR on the shift's own cost (``baselines.tvlqr.TvlqrPolicy``), its
# tracking term three times TVLQR's default (chosen on the default shift's neighbours)
TEACHER: dict[str, Any] = {"cost": "shift", "q": 3.0, "r": 3.0}


def unit(sc: Scenario) -> np.ndarray:
    """A scenario's coordinates in the unit cube of the ranges (``FIELDS`` order)."""
    return np.array([(getattr(sc, k) - lo) / (hi - lo) for k, (lo, hi) in RANDOM_RANGES.items()])


def optimum_key(scenario: Scenario, **more: Any) -> str:
    """What determines a point's optimum: the J* problem's parameters, scenario, options and
    schedule, and the solver (with ``more``: ``expert.problem_key``); not the code (an entry
    made by other code is found out by its replay, ``check_replays``, and a cached solve by
    its own key)."""
    options = jstar_options()
    return problem_key(Params(), scenario, options, options.schedule(), **more)


def entry_key(scenario: Scenario) -> str:
    """What determines a point's entry: its optimum (``optimum_key``) and the TVLQR that gave
    its gains (``TEACHER``)."""
    return optimum_key(scenario, teacher=TEACHER)


def closure_steps(phase: np.ndarray, x: np.ndarray, scenario: Scenario) -> np.ndarray:
    """The indices of a nominal's states (``x[k]``: before env step k, ``x[K]`` the end) from
    the lash traverse's start to its end at which the lash is closed (its end condition met):
    in the pool's mode only the traverse's end, the state after its last step."""

    spec = PHASES[Phase.BACKLASH]
    (lash,) = spec.end_conditions
    steps = np.flatnonzero(phase == Phase.BACKLASH)
    closed = []
    p = Params()
    for k in range(steps[0], steps[-1] + 2):
        z, u = [*map(float, x[k, :N_X]), 0.0], [float(v) for v in x[k, N_X:]]
        zdot = rhs(spec, z, u, p, scenario, FLOAT)
        if lash.residual(z, u, zdot, p, scenario, FLOAT) >= 0:  # as ``ocp.closure_node``
            closed.append(k)
    return np.array(closed, np.int64)


def read_summary(path: Path) -> dict[str, Any]:
    """An entry's summary (its JSON part)."""
    with np.load(path, allow_pickle=False) as data:
        return dict(json.loads(str(data["meta"])))


# -- the dataset -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Pool:
    """The kept points as arrays: P points, K env steps, 12 states and controls, 3 actions."""

    names: tuple[str, ...]
    scenarios: tuple[Scenario, ...]
    coords: np.ndarray  # (P, 4) ``unit`` coordinates
    objective: np.ndarray  # (P,) the OCP's J*
    replay_J: np.ndarray  # (P,) J of the optimum's replay in its env
    phase: np.ndarray  # (K,) the phase of each env step (the fixed schedule: one for all)
    x: np.ndarray  # (P, K + 1, 12) the nominal states before each step
    action: np.ndarray  # (P, K, 3)
    gains: np.ndarray  # (P, K, 3, 12)

    def __len__(self) -> int:
        return len(self.names)

    def without(self, keep: Iterable[int]) -> Pool:
        """The pool of the points ``keep`` (indices)."""
        idx = np.asarray(list(keep), np.int64)
        pick: Callable[[np.ndarray], np.ndarray] = lambda a: a[idx]  # noqa: E731
        return dataclasses.replace(
            self,
            names=tuple(self.names[i] for i in idx),
            scenarios=tuple(self.scenarios[i] for i in idx),
            coords=pick(self.coords),
            objective=pick(self.objective),
            replay_J=pick(self.replay_J),
            x=pick(self.x),
            action=pick(self.action),
            gains=pick(self.gains),
        )


def is_pool(folder: str | Path) -> bool:
    """Whether ``folder`` holds pool entries."""
    return Path(folder).is_dir() and any(Path(folder).glob(f"{ENTRY}-*.npz"))


def pool_folder(name: str | Path) -> Path:
    """A pool's folder by the name a run card keeps: as it is if it holds a pool (absolute,
    or relative to the working directory), else relative to the repository's root."""

    path = Path(name)
    if is_pool(path) or path.is_absolute():
        return path
    if is_pool(ROOT / path):
        return ROOT / path
    raise FileNotFoundError(f"no pool entries in {name} (nor in {ROOT / path})")


def load_pool(folder: str | Path) -> Pool:
    """Every intact entry of a pool folder that kept an optimum; a damaged entry, or one made
    for other parameters, options or solver, is an error naming it."""
    store = Store(Path(folder))
    rows = []
    for path in sorted(Path(folder).glob(f"{ENTRY}-*.npz")):
        with np.load(store.check(path.name), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            scenario = Scenario(**meta["scenario"])
            if entry_key(scenario) not in path.name:
                raise ValueError(f"{path}: made for other parameters, options or solver")
            if meta["kept"] is None:
                continue
            rows.append((meta, scenario, {k: data[k] for k in ("phase", "x", "action", "gains")}))
    if not rows:
        raise ValueError(f"{folder}: no pool entry with an optimum")
    phase = rows[0][2]["phase"]
    if any(not np.array_equal(r[2]["phase"], phase) for r in rows):
        raise ValueError(f"{folder}: the entries' phase schedules differ")
    return Pool(
        names=tuple(m["name"] for m, _, _ in rows),
        scenarios=tuple(sc for _, sc, _ in rows),
        coords=np.array([unit(sc) for _, sc, _ in rows]),
        objective=np.array([m["objective"] for m, _, _ in rows]),
        replay_J=np.array([m["replay_J"] for m, _, _ in rows]),
        phase=phase,
        x=np.stack([a["x"] for _, _, a in rows]),
        action=np.stack([a["action"] for _, _, a in rows]),
        gains=np.stack([a["gains"] for _, _, a in rows]),
    )


def replay_cost(scenario: Scenario, actions: np.ndarray) -> float:
    """J of a shift driven by ``actions`` (one per env step) open loop in ``Gearshift-v0``."""
    import gymnasium as gym

    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(scenario))
    env.reset(seed=0)
    for a in actions:
        _, _, terminated, truncated, info = env.step(a.astype(np.float32))
        if terminated or truncated:
            return float(info["shift"]["J"])
    raise ValueError("the actions end before the shift")


def check_replays(pool: Pool, rel: float = 1e-6) -> list[str]:
    """The points whose nominal actions, replayed in the env as it is now, no longer cost the
    J they cost when the entry was made (the env's code changed: rebuild the pool)."""
    return [
        name
        for name, sc, a, j in zip(
            pool.names, pool.scenarios, pool.action, pool.replay_J, strict=True
        )
        if abs(replay_cost(sc, a) - j) > rel * j
    ]


__all__ = [
    "ENTRY",
    "FIELDS",
    "TEACHER",
    "Pool",
    "check_replays",
    "closure_steps",
    "entry_key",
    "is_pool",
    "load_pool",
    "optimum_key",
    "pool_folder",
    "read_summary",
    "replay_cost",
    "unit",
]
