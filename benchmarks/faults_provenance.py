"""The fault table's rows of what a score is made of (the tester's probes of scores changed
without a word): a model without its run card, a model of another step length, seeds of the
batched env, a foreign ``SHA256SUMS``, a crash while training, numbers out of range. Each row
says what was injected, what should happen, and what did.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from fault_kit import PYTHON, ROOT, Fault, Row, gearshift, one_line_refusal, user_env

# these faults damage no cache entry: they run in the user's environment and its warm cache
SHIPPED_AGENT = ROOT / "results" / "agents" / "ppo-scratch-s0"  # J 8469 on the default shift


def model_of_another_env(work: Path) -> Row:
    """A shipped model scored without its run card, then with a card of another step length."""
    bare = work / "bare"
    bare.mkdir()
    for name in ("model.zip", "vecnormalize.npz"):
        shutil.copy(SHIPPED_AGENT / name, bare / name)
    out = work / "out"
    no_card = gearshift("evaluate", str(bare), "--scenarios", "default", "--out", str(out))
    card = json.loads((SHIPPED_AGENT / "run_card.json").read_text())
    card["config"]["env_kwargs"] = {"decision_every": 10, "dt": 0.002}
    (bare / "run_card.json").write_text(json.dumps(card))
    other = gearshift("evaluate", str(bare), "--scenarios", "default", "--out", str(out))
    results = {
        "no run card": one_line_refusal(no_card, "has no run_card.json"),
        "dt 2 ms": one_line_refusal(other, "learned at dt = 0.002 s"),
    }
    bad = [k for k, ok in results.items() if not ok]
    return Row(
        "a model scored in another env",
        not bad,
        0,
        f"refused: {sorted(k for k, ok in results.items() if ok)}"
        + (f"; not: {bad}" if bad else ""),
        silent=len(bad),
    )


_SEEDS = """
import gymnasium as gym, numpy as np
import gearshift_env

def members(seed, n):
    v = gym.make_vec("GearshiftRandom-v0", n, vectorization_mode="vector_entry_point",
                     scenario_pool=64).unwrapped
    v.reset(seed=seed)
    return v._member.tolist()

listed = members([0, 7, 9], 3)
print(listed[1] == members(7, 1)[0], listed[2] == members(9, 1)[0],
      members(5, 3) == members([5, 6, 7], 3), listed != members([0, 1, 2], 3))
"""


def seeds_of_the_batched_env(work: Path) -> Row:
    """reset(seed=[0, 7, 9]): every env seeded by its own entry (it once took the first only)."""
    done = subprocess.run(
        [str(PYTHON), "-c", _SEEDS], env=user_env(), capture_output=True, text=True
    )
    ok = done.returncode == 0 and done.stdout.split() == ["True"] * 4
    return Row("the batched env's seeds", ok, 0, done.stdout.strip() or done.stderr[-200:],
               silent=int(not ok))  # fmt: skip


def foreign_manifest(work: Path) -> Row:
    """A download's SHA256SUMS in a folder above the cache."""
    foreign = work / "SHA256SUMS"
    foreign.write_text(f"{'0' * 64} *some-download.iso\n")
    before = foreign.read_bytes()
    probe = (
        "from gearshift_env.infra.files import Store\n"
        f"s = Store({str(work / 'cache' / 'jstar')!r})\n"
        "s.put('a.npz', lambda p: p.write_bytes(b'abc'), key='k')\n"
        "print(s.shipped)\n"
    )
    store = subprocess.run(
        [str(PYTHON), "-c", probe], env=user_env(), capture_output=True, text=True
    )
    record = gearshift("verify", "--record", str(work / "cache"))
    ok = (
        store.stdout.strip() == "False"
        and foreign.read_bytes() == before
        and one_line_refusal(record, "no gearshift manifest")
        and not (work / "cache" / "SHA256SUMS").exists()
    )
    note = f"cache shipped: {store.stdout.strip() or store.stderr[-120:]}; file unchanged: "
    note += f"{foreign.read_bytes() == before}; verify --record exit {record.returncode}"
    return Row(
        "a foreign SHA256SUMS above the cache", ok, int(foreign.read_bytes() != before), note
    )


_CRASH = """
import json, sys
from pathlib import Path
from stable_baselines3 import PPO
from agents.config import TrainConfig
from agents.train import train

def full_disk(self, *args, **kwargs):
    raise OSError("No space left on device")

PPO.train = full_disk
out = Path(sys.argv[1])
try:
    train(TrainConfig(algo="ppo", env_id="Gearshift-v0", num_envs=2, timesteps=256,
                      hyperparameters={"n_steps": 32, "batch_size": 32, "n_epochs": 1},
                      progress_bar=False), out)
except OSError:
    pass
card = json.loads((out / "run_card.json").read_text())
print(card["status"], (out / "model.zip").exists(), card.get("error"))
"""


def crash_while_training(work: Path) -> Row:
    """A full disk while PPO learns: a crash, said as one (once written up as finished)."""
    done = subprocess.run(
        [str(PYTHON), "-c", _CRASH, str(work / "run")],
        env=user_env(),
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    words = done.stdout.split()
    ok = done.returncode == 0 and words[:2] == ["failed", "False"]
    return Row("a crash while training", ok, 0, done.stdout.strip() or done.stderr[-200:],
               silent=int(words[:1] == ["finished"]))  # fmt: skip


def counts_out_of_range(work: Path) -> Row:
    """CLI counts that started long work or gave tracebacks: usage errors before any work."""
    cases = {
        "simulate --seed -1": ("simulate", "--seed", "-1"),
        "bench --shifts 0": ("bench", "--shifts", "0"),
        "pool --jobs 0": ("pool", "--jobs", "0", "--out", str(work / "pool")),
        "pool --smooth -1": ("pool", "--smooth", "-1", "--out", str(work / "pool")),
        "demonstrations --jobs 0": ("demonstrations", "--jobs", "0"),
        "evaluate /dev/null": ("evaluate", "/dev/null", "--out", str(work / "ev")),
        "gamma 2.0": ("train", "--hyperparameters", '{"gamma": 2.0}', "--out", str(work / "t")),
    }
    bad = []
    for name, args in cases.items():
        done = gearshift(*args)
        if done.returncode != 2 or "Traceback" in done.stderr:
            bad.append(f"{name}: exit {done.returncode}")
    left = [p.name for p in (work / "pool", work / "t") if p.exists()]
    ok = not bad and not left
    note = f"{len(cases) - len(bad)} of {len(cases)} refused (exit 2)"
    return Row("counts out of range", ok, 0, note + (f"; not: {bad + left}" if not ok else ""))


F = Fault
FAULTS: dict[str, Fault] = {
    "model-other-env": F(model_of_another_env, "a shipped model without its run card; then with "
                         "a card of dt 2 ms", "evaluate exit 2 naming why, nothing scored"),
    "seed-list": F(seeds_of_the_batched_env, "reset(seed=[0, 7, 9]) of the batched env",
                   "each env seeded by its own entry"),
    "foreign-manifest": F(foreign_manifest, "a download's SHA256SUMS above the cache",
                          "the cache not shipped, the file untouched, verify --record refused"),
    "crash-training": F(crash_while_training, "a full disk while PPO learns",
                        "the run card failed with the error, no model"),
    "counts": F(counts_out_of_range, "CLI counts out of range, a file that is no policy",
                "exit 2 before any work, no traceback, no folder"),
}  # fmt: skip
