"""Learning curves: the training episodes' success rate and J against environment steps.

A run's ``learning_curve.csv`` has one row per report: the learner's steps, the environment
steps (learner steps times the decision interval), the episodes so far, and over the last
episodes the success rate and the median J (of all, and of the completed ones). The episodes
are the training policy's, exploration included. SB3 runs write it with
``agents.shift_curve.ShiftCurve``, the JAX learners with ``write_curve``; ``plot_curves`` draws
the files of several runs.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from pathlib import Path

from gearshift_env.analysis import pyplot, save_figure
from gearshift_env.infra.files import write_text

CURVE = "learning_curve.csv"
COLUMNS = (
    "learner_steps",
    "env_steps",
    "episodes",
    "success_rate",
    "J_median",
    "J_median_completed",
    "J_median_deterministic",  # the deterministic policy's shifts (the JAX learners'; else nan)
    "success_rate_deterministic",
)


def write_curve(path: str | Path, rows: Sequence[Mapping[str, float]]) -> None:
    """Write ``rows`` (of ``COLUMNS``) as a ``learning_curve.csv`` (atomically)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, extrasaction="ignore", restval="nan")
    writer.writeheader()
    writer.writerows(rows)
    write_text(Path(path), buffer.getvalue())


def read_curve(path: str | Path) -> list[dict[str, float]]:
    """The rows of a ``learning_curve.csv`` as floats."""
    with open(path, newline="") as f:
        return [{k: float(v or "nan") for k, v in row.items()} for row in csv.DictReader(f)]


def plot_curves(
    runs: Mapping[str, Sequence[str | Path]], path: str | Path, title: str = ""
) -> None:
    """Success rate and median J against env steps, one line per run folder, one colour per
    label (``runs``: label -> run folders, e.g. the seeds of one setting)."""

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
