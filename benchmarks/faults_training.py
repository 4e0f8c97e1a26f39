"""The fault-injection script's faults of training runs: two trainers on one folder, a
damaged checkpoint, ``kill -9`` (``benchmarks/faults.py``)."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

from fault_kit import PYTHON, ROOT, Fault, Row, damage, env_for, py

TRAIN = [
    "train",
    "--algo",
    "ppo",
    "--env",
    "Gearshift-v0",
    "--num-envs",
    "2",
    "--hyperparameters",
    '{"n_steps": 64, "batch_size": 64, "n_epochs": 1}',
    "--no-progress",
]


def start_training(work: Path, cache: Path, out: Path, steps: int, every: int) -> subprocess.Popen:
    cmd = [PYTHON, "-m", "gearshift_cli", *TRAIN]
    cmd += ["--timesteps", str(steps), "--checkpoint-every", str(every), "--out", str(out)]
    return subprocess.Popen(
        cmd, env=env_for(cache), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def two_trainers(work: Path) -> Row:
    """Two ``gearshift train --out X`` started together."""
    cache, out = work / "cache", work / "run"
    a, b = start_training(work, cache, out, 512, 256), start_training(work, cache, out, 512, 256)
    codes = sorted([a.wait(), b.wait()])
    errs = a.stderr.read() if a.stderr else ""  # type: ignore[union-attr]
    errs += b.stderr.read() if b.stderr else ""  # type: ignore[union-attr]
    card = json.loads((out / "run_card.json").read_text())
    ok = codes == [0, 2] and "in use" in errs and card["timesteps_done"] == 512
    return Row(
        "two trainers on one run folder",
        ok,
        int(card["timesteps_done"] != 512),
        f"exit codes {codes}; card {card['status']} at {card['timesteps_done']} steps",
    )


def corrupt_checkpoint(work: Path) -> Row:
    """The newest checkpoint of a run truncated, then the run resumed."""
    cache, out = work / "cache", work / "run"
    first = start_training(work, cache, out, 512, 128)
    first.wait()
    ckpt = out / "checkpoints"
    newest = max(int(p.stem.split("_")[1]) for p in ckpt.glob("model_*.zip"))
    damage(ckpt / f"model_{newest}.zip", "truncated")
    again = start_training(work, cache, out, 768, 128)
    code = again.wait()
    err = again.stderr.read() if again.stderr else ""  # type: ignore[union-attr]
    card = json.loads((out / "run_card.json").read_text())
    ok = code == 0 and card["timesteps_done"] == 768 and f"model_{newest}.zip" in err
    return Row(
        "truncated newest checkpoint",
        ok,
        0,  # the damaged checkpoint's steps are trained again from the previous one
        f"exit {code}; resumed to {card['timesteps_done']} steps; named: "
        f"{f'model_{newest}.zip' in err}",
    )


def killed_trainer(work: Path) -> Row:
    """``kill -9`` of a training run; its card read afterwards."""
    cache, out = work / "cache", work / "run"
    proc = start_training(work, cache, out, 10**7, 10**6)
    t_end = time.time() + 120
    card: dict = {}
    while time.time() < t_end:
        time.sleep(1)
        path = out / "run_card.json"
        if path.exists():
            card = json.loads(path.read_text())
            if card.get("session", {}).get("wall_time_s", 0) > 0:
                break
    proc.kill()
    proc.wait()
    read = py(
        "from agents.train import read_card; import json; "
        f"print(json.dumps(read_card({str(out)!r})))",
        cache,
        ROOT,
    )
    after = json.loads(read.stdout) if read.returncode == 0 else {}
    ok = after.get("status") == "killed" and after.get("wall_time_s", 0) > 0
    return Row(
        "kill -9 of a training run",
        ok,
        0,
        f"card: {after.get('status')}, wall time {after.get('wall_time_s', 0):.0f} s",
    )


TRAINING_FAULTS: dict[str, Fault] = {
    "two-trainers": Fault(two_trainers, "a second train on a folder in use",
                          "refused, the first run untouched"),
    "checkpoint-corrupt": Fault(corrupt_checkpoint, "the newest checkpoint truncated",
                                "named, the older one resumed"),
    "trainer-killed": Fault(killed_trainer, "kill -9 of train mid-run",
                            "resume to the end, the session booked as killed"),
}  # fmt: skip
