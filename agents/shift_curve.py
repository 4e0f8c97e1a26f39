"""``ShiftCurve``: the SB3 callback that writes a run's learning curve (``agents.curves``).

``gearshift train`` adds it; an rl-zoo3 file names it under ``callback``. It reads
``info["shift"]`` at each training episode's end and, every ``every`` learner steps, rewrites
``learning_curve.csv`` with the success rate and the median J over the last ``window`` episodes.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from .curves import CURVE, read_curve, write_curve

__all__ = ["ShiftCurve"]


class ShiftCurve(BaseCallback):
    """Writes ``folder/learning_curve.csv`` every ``every`` learner steps (``folder`` if given,
    else where the training env's ``Monitor`` writes, as in an rl-zoo3 run, else the logger's
    folder); a resumed run keeps the rows before its start."""

    def __init__(
        self, folder: str | Path | None = None, every: int = 50_000, window: int = 200
    ) -> None:
        super().__init__()
        if not isinstance(every, int) or every < 1 or not isinstance(window, int) or window < 1:
            raise ValueError(f"invalid every = {every!r} or window = {window!r}: ints >= 1")
        self.folder, self.every, self.window = folder, every, window
        self.recent: deque[tuple[bool, float]] = deque(maxlen=window)
        self.rows: list[dict[str, float]] = []
        self.episodes = 0
        self.next = every

    def _init_callback(self) -> None:
        folder = self.folder or _monitor_folder(self.training_env) or self.logger.get_dir()
        assert folder is not None  # SB3's logger always has a folder
        self.path = Path(folder) / CURVE
        start = self.model.num_timesteps  # (the callback's own count is set at its first step)
        if self.path.exists():  # resumed: the rows up to where this session starts
            self.rows = [r for r in read_curve(self.path) if r["learner_steps"] <= start]
            self.episodes = int(self.rows[-1]["episodes"]) if self.rows else 0
        self.next = (start // self.every + 1) * self.every
        self.decision_every = int(_env_attr(self.training_env, "decision_every", 1))

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            shift = info.get("shift")
            if shift is not None:
                self.recent.append((bool(shift["success"]), float(shift["J"])))
                self.episodes += 1
        if self.num_timesteps >= self.next and self.recent:
            self.next += self.every
            self._write()
        return True

    def _write(self) -> None:
        success = np.array([s for s, _ in self.recent])
        cost = np.array([j for _, j in self.recent])
        row = {
            "learner_steps": float(self.num_timesteps),
            "env_steps": float(self.num_timesteps * self.decision_every),
            "episodes": float(self.episodes),
            "success_rate": float(success.mean()),
            "J_median": float(np.median(cost)),
            "J_median_completed": float(np.median(cost[success])) if success.any() else math.nan,
        }
        self.rows.append(row)
        self.logger.record("shift/success_rate", row["success_rate"])
        self.logger.record("shift/J_median", row["J_median"])
        write_curve(self.path, self.rows)


def _env_attr(venv: Any, name: str, default: Any) -> Any:
    """An attribute of the (wrapped) training env's first env, else ``default``."""
    try:
        return venv.get_attr(name, [0])[0]
    except (AttributeError, TypeError, IndexError):
        return default


def _monitor_folder(venv: Any) -> str | None:
    """Where the training env's ``VecMonitor`` or first ``Monitor`` writes (rl-zoo3's run
    folder), if it has one."""
    layer, writer = venv, None
    while layer is not None and writer is None:  # the VecEnv wrappers
        writer, layer = getattr(layer, "results_writer", None), getattr(layer, "venv", None)
    writer = writer or _env_attr(venv, "results_writer", None)  # the single envs' Monitor
    handle = getattr(writer, "file_handler", None)
    return str(Path(handle.name).parent) if handle is not None else None
