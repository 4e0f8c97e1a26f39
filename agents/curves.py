"""Learning curves: the training episodes' success rate and J against environment steps.

``ShiftCurve`` is an SB3 callback (``gearshift train`` adds it; an rl-zoo3 file names it under
``callback``): it reads ``info["shift"]`` at each training episode's end and, every ``every``
learner steps, rewrites ``learning_curve.csv`` (atomically) with one row per report: the
learner's steps, the environment steps (learner steps times the decision interval), the
episodes so far, and over the last ``window`` episodes the success rate and the median J (of
all, and of the completed ones). The episodes are the training policy's, exploration included.
``plot_curves`` draws the files of several runs.
"""

from __future__ import annotations

import csv
import io
import math
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from gearshift_env.infra.files import write_text

CURVE = "learning_curve.csv"
COLUMNS = (
    "learner_steps",
    "env_steps",
    "episodes",
    "success_rate",
    "J_median",
    "J_median_completed",
)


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
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(self.rows)
        write_text(self.path, buffer.getvalue())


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


def read_curve(path: str | Path) -> list[dict[str, float]]:
    """The rows of a ``learning_curve.csv`` as floats."""
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def plot_curves(
    runs: Mapping[str, Sequence[str | Path]], path: str | Path, title: str = ""
) -> None:
    """Success rate and median J against env steps, one line per run folder, one colour per
    label (``runs``: label -> run folders, e.g. the seeds of one setting)."""
    from gearshift_env.analysis import pyplot, save_figure

    plt = pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for colour, (label, folders) in enumerate(runs.items()):
        for k, folder in enumerate(folders):
            rows = read_curve(Path(folder) / CURVE)
            steps = [r["env_steps"] / 1e6 for r in rows]
            style = {"color": f"C{colour}", "lw": 1.0, "label": label if k == 0 else None}
            top.plot(steps, [100 * r["success_rate"] for r in rows], **style)
            bottom.plot(steps, [r["J_median"] for r in rows], **style)
    top.set_ylabel("success [%] (last episodes)")
    bottom.set_ylabel("median J")
    bottom.set_yscale("log")
    bottom.set_xlabel("environment steps [M]")
    top.legend(fontsize=8)
    if title:
        top.set_title(title, fontsize=10)
    save_figure(fig, Path(path))


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.curves OUT.png LABEL=FOLDER[,FOLDER...] ...``: draw run folders'
    learning curves (the seeds of a label share its colour)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m agents.curves", description=main.__doc__)
    parser.add_argument("out", help="picture file (.png, .svg)")
    parser.add_argument("runs", nargs="+", help="LABEL=FOLDER[,FOLDER...]")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    runs: dict[str, list[str]] = {}
    for item in args.runs:
        label, sep, folders = item.rpartition("=")  # a label may hold "="
        if not sep or not folders:
            parser.error(f"invalid run {item!r}: LABEL=FOLDER[,FOLDER...]")
        runs[label] = folders.split(",")
    plot_curves(runs, args.out, args.title)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
