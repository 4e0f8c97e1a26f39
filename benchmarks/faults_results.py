"""Faults where a number could change without anyone being told, or work be lost or hang: a
damaged yardstick, an altered shipped file, a policy folder that runs code, an output that
cannot be written, a paused lock holder, inputs out of range, another solver, a writer in
another PID namespace (``benchmarks/faults.py`` runs them beside the cache faults).

Each row counts, beside survival and lost data, the results that changed **silently**: a
command that exited 0 with a number other than the one the repository's files give, and no word
of why."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
import zipfile
from pathlib import Path

import numpy as np
from fault_kit import PYTHON, ROOT, Fault, Row, gearshift, one_line_refusal, user_env

import baselines.ocp.digest as solves
from baselines.jstar import BEST, jstar
from gearshift_env.infra.files import Store, digest_file, sweep
from gearshift_env.infra.manifest import MANIFEST, start
from gearshift_env.infra.processes import pid_alive

SHIPPED = ROOT / "results"


def _shipped_copy(work: Path, *folders: str) -> Path:
    """A copy of ``results/<folder>`` for each folder, under a manifest of their lines."""
    root = work / "results"
    for folder in folders:
        shutil.copytree(SHIPPED / folder, root / folder)
    lines = (SHIPPED / MANIFEST).read_text().splitlines()
    mine = [ln for ln in lines if any(ln.split("  ", 1)[1].startswith(f + "/") for f in folders)]
    start(root).write_text("".join(ln + "\n" for ln in mine))
    return root


def _default_best(folder: Path) -> Path:

    sol = jstar(None, folder, solve=False)
    assert sol is not None
    return Path(sol.meta["cached"])


def _heuristic_j(folder: Path, out: Path, *flags: str) -> tuple[int, str, dict]:
    done = gearshift(
        "evaluate", "heuristic", "--scenarios", "default", "--no-plots",
        "--jstar-cache", str(folder), "--out", str(out), *flags,
    )  # fmt: skip
    summary = json.loads((out / "summary.json").read_text()) if done.returncode == 0 else {}
    return done.returncode, done.stderr + done.stdout, summary


def _shipped_gap(policy: str) -> float:
    return json.loads((SHIPPED / "evaluate" / policy / "summary.json").read_text())["default"][
        "mean_gap"
    ]


def _single_path_stand_in(best: Path) -> None:
    """A single-path J* beside the best-known one (the shipped folder holds only the best):
    a copy of it under the single-path entry's name, the same key."""

    for p in (best, best.with_name(best.name + ".sha256.json")):
        shutil.copy(p, p.with_name(p.name.replace(f"{BEST}-", "jstar-", 1)))


def damaged_yardstick(work: Path) -> Row:
    """The default's best-known J* truncated in a J* folder (a cache) that also holds a
    single-path J*: evaluate, then evaluate asking explicitly for the fallback."""
    folder = work / "jstar"
    shutil.copytree(SHIPPED / "jstar", folder)
    best = _default_best(folder)
    _single_path_stand_in(best)
    best.write_bytes(best.read_bytes()[: best.stat().st_size // 2])
    rc, said, _ = _heuristic_j(folder, work / "ev")
    named = best.name in said and "gearshift jstar" in said
    kept = best.exists() and not list(folder.glob("*.corrupt-*"))
    rc_fb, _, summary = _heuristic_j(folder, work / "ev-fallback", "--jstar-fallback")
    flagged = best.name in json.dumps(summary.get("jstar_fallbacks", {}))
    ok = rc == 1 and named and kept and rc_fb == 0 and flagged
    return Row(
        "damaged best-known J*",
        ok,
        int(not best.exists()),
        f"exit {rc}, file and repair named: {named}, left in place: {kept}; with "
        f"--jstar-fallback exit {rc_fb}, the summary names the fallback: {flagged}",
        silent=int(rc == 0),
    )


def altered_shipped_jstar(work: Path) -> Row:
    """A shipped J*'s objective halved and its checksum sidecar recomputed to match."""

    root = _shipped_copy(work, "jstar")
    best = _default_best(root / "jstar")
    with np.load(best, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["meta"]))
    meta["objective"] /= 2
    arrays["meta"] = np.array(json.dumps(meta))
    with best.open("wb") as f:
        np.savez_compressed(f, **arrays)
    side = best.with_name(best.name + ".sha256.json")
    record = json.loads(side.read_text())
    record.update(sha256=digest_file(best), size=best.stat().st_size)
    side.write_text(json.dumps(record))
    rc, said, _ = _heuristic_j(root / "jstar", work / "ev")
    named = best.name in said and "git checkout" in said
    verify = gearshift("verify", str(root))
    listed = verify.returncode == 1 and f"altered: {best}" in verify.stdout
    ok = rc == 1 and named and listed and best.exists()
    return Row(
        "shipped J* altered, its sidecar recomputed",
        ok,
        0,
        f"evaluate exit {rc}, named with its restore: {named}; gearshift verify lists it: {listed}",
        silent=int(rc == 0),
    )


class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path.write_text, (self.marker, "ran"))


def pickle_in_a_policy_folder(work: Path) -> Row:
    """A payload in a policy folder: as ``vecnormalize.pkl``, and in every pickled entry of
    ``model.zip``'s data; ``gearshift evaluate FOLDER`` on each."""
    import base64
    import pickle

    marker = work / "payload-ran"
    run = work / "run"
    shutil.copytree(SHIPPED / "agents" / "ppo-scaled-s0", run)
    npz = (run / "vecnormalize.npz").read_bytes()
    (run / "vecnormalize.npz").unlink()
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    args = ("evaluate", str(run), "--scenarios", "default", "--no-plots", "--out")
    refused = gearshift(*args, str(work / "ev1"), "--jstar-cache", str(SHIPPED / "jstar"))
    said_flag = "--trust-pickle" in refused.stderr
    ran_first = marker.exists()
    (run / "vecnormalize.pkl").unlink()
    (run / "vecnormalize.npz").write_bytes(npz)
    model = run / "model.zip"
    with zipfile.ZipFile(SHIPPED / "agents" / "ppo-scaled-s0" / "model.zip") as src:
        items = [(i, src.read(i.filename)) for i in src.infolist()]
    with zipfile.ZipFile(model, "w") as dst:
        for item, data in items:
            if item.filename == "data":
                entries = json.loads(data)
                for entry in entries.values():
                    if isinstance(entry, dict) and ":serialized:" in entry:
                        entry[":serialized:"] = base64.b64encode(
                            pickle.dumps(_Payload(marker))
                        ).decode()
                data = json.dumps(entries).encode()
            dst.writestr(item, data)
    scored = gearshift(*args, str(work / "ev2"), "--jstar-cache", str(SHIPPED / "jstar"))
    gap = json.loads((work / "ev2" / "summary.json").read_text())["default"]["mean_gap"]
    same = scored.returncode == 0 and abs(gap - _shipped_gap("ppo-scaled-s0")) < 1e-12
    ok = refused.returncode == 2 and said_flag and not ran_first and not marker.exists() and same
    return Row(
        "code in a policy folder's pickles",
        ok,
        0,
        f"vecnormalize.pkl: exit {refused.returncode}, --trust-pickle named: {said_flag}, payload "
        f"ran: {ran_first}; model.zip's pickles: exit {scored.returncode}, payload ran: "
        f"{marker.exists()}, scored as shipped: {same}",
        silent=int(scored.returncode == 0 and not same),
    )


def unwritable_outputs(work: Path) -> Row:
    """``--out`` in a place that cannot be written (``/proc``) for the long commands."""
    cases = {
        "solve": ("solve", "--problem", "min-time", "--out", "/proc/gearshift-x.npz"),
        "bench": ("bench", "--out", "/proc/gearshift-x.json"),
        "evaluate": ("evaluate", "heuristic", "--out", "/proc/gearshift-x"),
        "train": ("train", "--timesteps", "1024", "--out", "/proc/gearshift-x"),
        "reproduce": ("reproduce", "--out", "/proc/gearshift-x"),
    }
    notes, ok = [], True
    for name, args in cases.items():
        t0 = time.perf_counter()
        done = gearshift(*args)
        seconds = time.perf_counter() - t0
        good = done.returncode == 2 and "cannot write" in done.stderr and seconds < 30
        ok = ok and good
        notes.append(f"{name} exit {done.returncode} in {seconds:.1f} s")
    return Row("output that cannot be written", ok, 0, "; ".join(notes))


_HOLDER = """
import sys, time
from gearshift_env.infra.files import Store
with Store(sys.argv[1]).lock("entry.npy"):
    print("held", flush=True)
    time.sleep(600)
"""
_WAITER = """
import sys, numpy as np
from gearshift_env.infra.files import Store
store = Store(sys.argv[1])
def make(tmp):
    with open(tmp, "wb") as f:
        np.save(f, np.arange(5.0))
print(store.get("entry.npy", make, lambda p: np.load(p)).sum())
"""


def paused_lock_holder(work: Path) -> Row:
    """The holder of an entry's lock stopped (as by Ctrl-Z); another process wants the entry,
    with ``GEARSHIFT_LOCK_TIMEOUT=8``; then the holder is killed and the entry asked for again."""
    folder = work / "store"
    holder = subprocess.Popen(
        [PYTHON, "-c", _HOLDER, str(folder)], cwd=ROOT, env=user_env(), stdout=subprocess.PIPE
    )
    assert holder.stdout is not None and holder.stdout.readline().strip() == b"held"
    os.kill(holder.pid, signal.SIGSTOP)
    t0 = time.perf_counter()
    waiter = subprocess.Popen(
        [PYTHON, "-c", _WAITER, str(folder)],
        cwd=ROOT,
        env=user_env(GEARSHIFT_LOCK_TIMEOUT="8"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert waiter.stderr is not None
    first = waiter.stderr.readline()
    said_after = time.perf_counter() - t0
    rest = waiter.communicate(timeout=120)[1]
    ended_after = time.perf_counter() - t0
    named = f"held by pid {holder.pid}" in first
    timed_out = waiter.returncode != 0 and "not acquired in 8 s" in rest
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    after = subprocess.run(
        [PYTHON, "-c", _WAITER, str(folder)],
        cwd=ROOT,
        env=user_env(),
        capture_output=True,
        text=True,
    )
    made = after.returncode == 0 and after.stdout.strip() == "10.0"
    ok = named and timed_out and made
    return Row(
        "paused lock holder",
        ok,
        0,
        f"holder named after {said_after:.1f} s: {named}; wait ended after {ended_after:.1f} s "
        f"with a LockTimeout: {timed_out}; after the holder died the entry was made: {made}",
    )


def inputs(work: Path) -> Row:
    """Inputs that once passed but should not, or failed but should not."""
    run = work / "run"
    cli = {
        "--num-envs 0": (("train", "--num-envs", "0"), "invalid num_envs = 0"),
        "--env Nope-v0": (("train", "--env", "Nope-v0"), "unknown env id"),
        "n_steps 'x'": (("train", "--hyperparameters", '{"n_steps":"x"}'), "invalid hyperparam"),
    }
    results = {}
    for name, (args, text) in cli.items():
        done = gearshift(*args, "--out", str(run))
        results[name] = one_line_refusal(done, text) and not run.exists()
    done = gearshift("refresh", str(work / "nonexistent"))
    results["refresh of no folder"] = one_line_refusal(done, "no solution folder")
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "vecnormalize_512.npz").write_bytes(b"")
    done = gearshift("train", "--timesteps", "1024", "--out", str(run), "--no-progress")
    results["resume without run card"] = one_line_refusal(done, "without its run_card.json")
    results.update(_env_inputs())
    bad = [name for name, good in results.items() if not good]
    return Row(
        f"inputs ({len(results)} cases)",
        not bad,
        0,
        f"{len(results) - len(bad)} of {len(results)} as expected"
        + (f"; not: {bad}" if bad else ""),
        silent=sum(not results[n] for n in ("--num-envs 0", "m_veh=True", "backlash_deg=720")),
    )


_ENV_INPUTS = """
import json, warnings
import gymnasium as gym, numpy as np
import gearshift_env

def accepted(**scenario):
    try:
        gym.make("Gearshift-v0", scenario=scenario).reset(seed=0)
    except ValueError:
        return False
    return True

results = {
    "m_veh=np.int64(40000)": accepted(m_veh=np.int64(40000)),
    "m_veh=np.float32(40000)": accepted(m_veh=np.float32(40000)),
    "m_veh=True": not accepted(m_veh=True),
    "backlash_deg=720": not accepted(backlash_deg=720),
}
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    gym.make("Gearshift-v0", dt=0.003).reset(seed=0)
results["dt=0.003 warns"] = any("reference" in str(w.message) for w in caught)
print(json.dumps(results))
"""


def _env_inputs() -> dict[str, bool]:
    """The env's inputs, in a fresh process (the slow-backend warning is said once a process)."""
    done = subprocess.run(
        [PYTHON, "-c", _ENV_INPUTS], cwd=ROOT, env=user_env(), capture_output=True, text=True
    )
    if done.returncode != 0:
        return {"env inputs ran": False}
    return {k: bool(v) for k, v in json.loads(done.stdout.strip().splitlines()[-1]).items()}


def another_solver(work: Path) -> Row:
    """The default's J* asked for under another CasADi release (its version patched)."""

    folder = work / "jstar"
    shutil.copytree(SHIPPED / "jstar", folder)
    real = solves.solver_version
    served_now = jstar(None, folder, solve=False) is not None
    solves.solver_version = lambda: "casadi 9.9.9"  # type: ignore[assignment]
    try:
        served_other = jstar(None, folder, solve=False) is not None
    finally:
        solves.solver_version = real  # type: ignore[assignment]
    ok = served_now and not served_other
    return Row(
        "optimum of another solver release",
        ok,
        0,
        f"served under this release: {served_now}; under another: {served_other}",
        silent=int(served_other),
    )


_SLOW_WRITER = """
import sys, time
from gearshift_env.infra.files import Store
def write(tmp):
    tmp.write_bytes(b"x" * 1000)
    print("writing", tmp.name, flush=True)
    time.sleep(4)
Store(sys.argv[1]).put("entry.bin", write)
print("done", flush=True)
"""


def writer_in_another_pid_namespace(work: Path) -> Row:
    """A writer in its own PID namespace (``unshare --pid``, as a container sharing the
    cache) is half-way through a write when a process here sweeps the folder."""

    folder = work / "store"
    folder.mkdir()
    # processes there first, until the writer's PID there is one that no process has here:
    # the case where a PID-only judgement calls a live writer dead
    free = next(p for p in range(100, 30000) if not any(pid_alive(p + k) for k in range(8)))
    inner = (
        f"while :; do /bin/true & p=$!; wait $p; [ $p -ge {free} ] && break; done; "
        f'{PYTHON} -c "$0" "$1"'
    )
    cmd = ["unshare", "--pid", "--fork", "--mount-proc", "sh", "-c", inner, _SLOW_WRITER]
    cmd.append(str(folder))
    writer = subprocess.Popen(
        cmd, cwd=ROOT, env=user_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert writer.stdout is not None
    line = writer.stdout.readline().split()
    if len(line) != 2:  # no unshare here (a container without the right): a foreign name
        writer.wait()
        why = writer.stderr.read().strip().splitlines()[-1:] if writer.stderr else []
        return _simulated_foreign_writer(folder, why[0] if why else "unshare failed")
    temp = line[1]
    pid = int(temp.split(".")[-3].rpartition("-")[2])
    old_rule_dead = not pid_alive(pid)  # what a PID-only judgement would have said
    swept = sweep(folder)
    out, _ = writer.communicate(timeout=60)
    survived = writer.returncode == 0 and "done" in out and not swept
    intact = survived and Store(folder).check("entry.bin") is not None
    return Row(
        "writer in another PID namespace",
        survived and intact,
        int(not intact),
        f"its temporary {temp} (PID {pid} there; a PID-only judgement here: "
        f"{'dead' if old_rule_dead else 'alive'}) kept by the sweep: {not swept}; its write "
        f"finished intact: {intact}",
    )


def _simulated_foreign_writer(folder: Path, why: str) -> Row:
    """A live temporary named as a writer of another namespace with a PID dead here writes."""

    dead = subprocess.Popen(["true"])
    dead.wait()
    temp = folder / f".entry.bin.0badcafe-{dead.pid}.ab12cd34.tmp"
    temp.write_bytes(b"x" * 1000)
    kept = not sweep(folder) and temp.exists()
    return Row(
        "writer in another PID namespace",
        kept,
        int(not kept),
        f"simulated ({why}): a temporary of another namespace with a PID dead here kept: {kept}",
    )


F = Fault
FAULTS: dict[str, Fault] = {
    "yardstick-damaged": F(damaged_yardstick, "the default's best J* truncated in a J* folder",
                           "evaluate exit 1 naming it and its repair, the file kept; "
                           "--jstar-fallback scores and says so"),
    "shipped-altered": F(altered_shipped_jstar,
                         "a shipped J*'s objective halved, its sidecar recomputed",
                         "evaluate exit 1 naming it and git checkout; verify lists it"),
    "policy-pickle": F(pickle_in_a_policy_folder,
                       "a code payload as vecnormalize.pkl, then in model.zip's pickles",
                       "refused without --trust-pickle; model.zip scored, nothing run"),
    "unwritable-out": F(unwritable_outputs, "--out under /proc for solve, bench, evaluate, "
                        "train, reproduce", "exit 2 before any work"),
    "paused-lock": F(paused_lock_holder, "the holder of an entry's lock stopped (SIGSTOP)",
                     "the holder named after 3 s; GEARSHIFT_LOCK_TIMEOUT ends the wait"),
    "inputs": F(inputs, "CLI values out of range, unknown env, bad types, no run card; "
                "NumPy scalars, booleans and ranges in the env", "refused in one line "
                "(exit 2, nothing left) or accepted, as each should"),
    "solver-version": F(another_solver, "the J* asked for under another CasADi release",
                        "not served (another key)"),
    "foreign-writer": F(writer_in_another_pid_namespace,
                        "a writer in another PID namespace mid-write while this one sweeps",
                        "its temporary kept, its write intact"),
}  # fmt: skip
