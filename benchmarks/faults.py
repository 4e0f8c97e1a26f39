"""Fault injection: every cache and result file under concurrency, damage and kills, and every
place a number could change without a word (``faults_results``, ``faults_training``).

Each fault runs in a scratch folder, mostly in separate processes, and is scored by three
counts: did the program survive (no crash, no hang; a bad entry named and rebuilt, a competing
writer refused or serialised), was finished data lost, and did a result change silently (exit
0 with another number and no word of why). The table is printed and written as JSON::

    python benchmarks/faults.py [--only NAME ...] [--out results/benchmarks/faults.json]

The test suite runs the same faults (``tests/gearshift_env/test_faults.py``); ``--list`` names them.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # its sibling modules, however run
import faults_results as R
from fault_kit import (
    PYTHON,
    ROOT,
    Fault,
    Row,
    calls,
    counting_compiler,
    damage,
    env_for,
    kill_when,
    leftovers,
    processes,
    py,
    scratch,
    table,
)
from faults_keys import stale_key
from faults_provenance import FAULTS as PROVENANCE_FAULTS
from faults_training import TRAINING_FAULTS

from gearshift_env.infra.files import write_json

_WARM: dict[str, Path] = {}


def _warm_nlp(work: Path) -> tuple[Path, str]:
    """A private cache holding the compiled NLP (built once per run of this script, then
    copied for each fault that needs it) and the min-time solve's printed result."""
    import shutil

    if "cache" not in _WARM:
        base = Path(tempfile.mkdtemp(prefix="gearshift-faults-warm-"))
        first = py(_SOLVE, base / "cache", ROOT)
        if first.returncode != 0:
            raise RuntimeError(f"the reference solve failed: {first.stderr[-500:]}")
        _WARM["cache"], _WARM["result"] = base / "cache", Path(first.stdout.strip())
    cache = work / "cache"
    shutil.copytree(_WARM["cache"], cache)
    return cache, str(_WARM["result"])


# -- faults ----------------------------------------------------------------------------------
_WRITER = """
import sys, time, numpy as np
from gearshift_env.infra.files import Store
store, k = Store(sys.argv[1]), int(sys.argv[2])
while not (store.root / "ready").exists():  # until the reader reads
    time.sleep(0.01)
for i in range(int(sys.argv[3])):
    data = np.full(20000, float(k * 100000 + i))
    def write(tmp, data=data):
        with open(tmp, "wb") as f:
            np.save(f, data)
    with store.lock("entry.npy"):
        store.put("entry.npy", write, key="k")
"""
_READER = """
import sys, time, warnings, numpy as np
from gearshift_env.infra.files import Store
warnings.simplefilter("error")  # a damaged entry would be reported by a warning
store, bad, good, t_end = Store(sys.argv[1]), 0, 0, time.time() + 600
store.root.mkdir(parents=True, exist_ok=True)
(store.root / "ready").touch()
while time.time() < t_end and not (store.root / "done").exists():
    try:
        a = store.load("entry.npy", np.load, key="k")
    except Warning:
        bad += 1
        continue
    if a is not None:
        bad += int(not (a == a[0]).all())
        good += 1
print(good, bad)
"""


def concurrent_writers(work: Path) -> Row:
    """Two processes replace one entry 150 times each while a third reads it."""
    cache = work / "cache"
    folder = work / "store"
    for name, code in (("writer.py", _WRITER), ("reader.py", _READER)):
        (work / name).write_text(code)
    env = env_for(cache)
    reader = subprocess.Popen(
        [PYTHON, str(work / "reader.py"), str(folder), "25"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    writers = [
        subprocess.Popen(
            [PYTHON, str(work / "writer.py"), str(folder), str(k), "150"],
            env=env,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        for k in (1, 2)
    ]
    errors = sum(w.wait() != 0 for w in writers)
    (folder / "done").touch()
    out, _ = reader.communicate()
    good, bad = (int(v) for v in out.split()) if out.strip() else (0, -1)
    ok = errors == 0 and bad == 0 and good > 0 and reader.returncode == 0
    return Row(
        "two writers and a reader on one entry",
        ok,
        int(bad != 0),
        f"300 writes, {errors} failed; {good} reads, {bad} corrupt",
    )


def compile_once(work: Path) -> Row:
    """Four processes build the env's compiled step on an empty cache at once."""
    cache = work / "cache"
    cc, log = counting_compiler(work)
    code = (
        "import gymnasium as gym, gearshift_env; "
        "print(gym.make('Gearshift-v0').unwrapped.sim.backend)"
    )
    procs = [
        subprocess.Popen(
            [PYTHON, "-c", code],
            env=env_for(cache, CC=str(cc)),
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        for _ in range(4)
    ]
    backends = [p.communicate()[0].strip() for p in procs]
    compiles = calls(log)
    ok = compiles == 1 and backends == ["compiled"] * 4
    return Row(
        "four processes, one kernel, empty cache", ok, 0, f"{compiles} compile(s); {backends}"
    )


_SHIFT_J = """
import gymnasium as gym, warnings, gearshift_env
from baselines.heuristic import HeuristicPolicy, run_episode
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    env = gym.make("Gearshift-v0")
    s = run_episode(env, HeuristicPolicy(env), seed=0)
print(repr(s["J"]), env.unwrapped.sim.backend)
for w in caught:
    print("WARNING", w.message)
"""


def damaged_kernel(work: Path, how: str) -> Row:
    """The env's compiled step library, truncated or with one byte altered."""
    cache = work / "cache"
    first = py(_SHIFT_J, cache, ROOT)
    (lib,) = (cache / "kernels").glob("*.so")
    damage(lib, how)
    again = py(_SHIFT_J, cache, ROOT)
    named = str(lib) in again.stdout
    same = first.stdout.split()[:2] == again.stdout.split()[:2]
    ok = first.returncode == 0 and again.returncode == 0 and named and same
    return Row(
        f"{how} kernel library",
        ok,
        int(not same),
        f"exit {again.returncode}; named: {named}; J {first.stdout.split()[:1]} -> "
        f"{again.stdout.split()[:1]}",
    )


_SOLVE = """
import sys, warnings
from baselines.ocp import OcpOptions, ShiftOcp, solve_robust
warnings.simplefilter("always")
sol = solve_robust(ShiftOcp(options=OcpOptions(problem="min-time")))
print(repr(sol.objective), sol.stats.status)
"""


def damaged_nlp(work: Path, how: str) -> Row:
    """The compiled NLP library of the OCP, truncated or with one byte altered."""
    cache, before = _warm_nlp(work)
    lib = max((cache / "nlp").glob("*.so"), key=lambda p: p.stat().st_size)
    damage(lib, how)
    again = py(_SOLVE, cache, ROOT)
    named = str(lib) in again.stderr
    same = before == again.stdout.strip()
    ok = again.returncode == 0 and named and same
    return Row(
        f"{how} NLP library",
        ok,
        int(not same),
        f"exit {again.returncode}; named: {named}; {before} -> {again.stdout.strip()}",
    )


_SOLVE_CMD = ["solve", "--problem", "min-time"]


def solve_out_suffixes(work: Path) -> Row:
    """``gearshift solve --out`` with an odd suffix and with none."""
    cache, _ = _warm_nlp(work)
    lost, notes = 0, []
    for name in ("min-time.sol", "min-time"):
        out = work / "out" / name
        proc = subprocess.run(
            [PYTHON, "-m", "gearshift_cli", *_SOLVE_CMD, "--out", str(out)],
            env=env_for(cache),
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        check = py(
            "from baselines.ocp import load_solution; "
            f"print(load_solution({str(out)!r}).objective)",
            cache,
            ROOT,
        )
        fine = proc.returncode == 0 and check.returncode == 0
        lost += int(not fine)
        notes.append(f"{name}: exit {proc.returncode}, readable {check.returncode == 0}")
    left = [p.name for p in (work / "out").iterdir() if p.name not in ("min-time.sol", "min-time")]
    return Row("solve --out with any suffix", lost == 0 and not left, lost, "; ".join(notes))


_JSTAR = """
import sys, warnings
from baselines.jstar import jstar
warnings.simplefilter("always")
sol = jstar(None, sys.argv[1], solve=sys.argv[2] == "1")
print(None if sol is None else repr(sol.objective))
"""


def corrupt_jstar(work: Path) -> Row:
    """The default J*, solved into a folder, truncated, then asked for without and with
    solving."""
    cache, _ = _warm_nlp(work)
    folder = work / "jstar"
    (work / "jstar.py").write_text(_JSTAR)

    def ask(solve: bool) -> subprocess.CompletedProcess:
        cmd = [PYTHON, str(work / "jstar.py"), str(folder), str(int(solve))]
        return subprocess.run(cmd, env=env_for(cache), capture_output=True, text=True, cwd=ROOT)

    first = ask(True)
    entry = min(folder.glob("jstar-*.npz"), key=lambda p: p.stat().st_mtime)  # the first rung
    damage(entry, "truncated")
    flagged, solved = ask(False), ask(True)
    named = str(entry) in flagged.stderr
    same = solved.stdout.strip() == first.stdout.strip() != "None"
    ok = first.returncode == flagged.returncode == solved.returncode == 0
    ok = ok and flagged.stdout.strip() == "None" and named and same
    return Row(
        "corrupt J* file",
        ok,
        int(not same),
        f"named: {named}; without solving: {flagged.stdout.strip()}; re-solved: "
        f"{solved.stdout.strip()} (was {first.stdout.strip()})",
    )


def killed_compile(work: Path, what: str) -> Row:
    """``kill -9`` of a process while its compiler runs (the env kernel or the NLP)."""
    cache = work / "cache"
    cc, _ = counting_compiler(work)
    marker = f"gearshift-fault-{os.getpid()}-{what}"
    code = (
        "import gymnasium as gym, gearshift_env; gym.make('Gearshift-v0')"
        if what == "kernel"
        else _SOLVE
    )
    wrapped = work / f"{marker}.py"
    wrapped.write_text(code)
    proc = subprocess.Popen(
        [PYTHON, str(wrapped)],
        env=env_for(cache, CC=str(cc), GEARSHIFT_NLP_OPT="-O0"),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    killed = kill_when(proc, str(cache), 600)
    time.sleep(2.0)
    orphans = processes(str(cache))
    py(
        "from gearshift_env.infra.files import Store; "
        "from gearshift_env.infra.codegen import cache_root; "
        "[Store(cache_root() / k) for k in ('kernels', 'nlp')]",
        cache,
        ROOT,
    )
    left = leftovers(cache)
    ok = killed and not orphans and not left
    return Row(
        f"kill -9 during the {what} compile",
        ok,
        0,
        f"killed: {killed}; compilers left: {len(orphans)}; leftovers after restart: {left}",
    )


def killed_solve(work: Path) -> Row:
    """``kill -9`` of a process in the middle of an OCP solve (the library already built)."""
    cache, _ = _warm_nlp(work)
    (work / "solve.py").write_text(
        "from baselines.solves import cached_solve\n"
        "from baselines.ocp import OcpOptions, ShiftOcp\n"
        f"cached_solve(ShiftOcp(options=OcpOptions(problem='min-jerk')), {str(work / 'sol')!r})\n"
    )
    proc = subprocess.Popen([PYTHON, str(work / "solve.py")], env=env_for(cache), cwd=ROOT)
    time.sleep(8.0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    Path(work / "sol").mkdir(exist_ok=True)
    py(f"from gearshift_env.infra.files import Store; Store({str(work / 'sol')!r})", cache, ROOT)
    left = [p.name for p in (work / "sol").iterdir() if p.name != ".locks"]
    orphans = processes(str(work / "solve.py"))
    ok = not left and not orphans
    return Row("kill -9 during a solve", ok, 0, f"orphans: {len(orphans)}; files left: {left}")


_COLD = """
import warnings
from agents.evaluate import evaluate, load_policy
r = evaluate(load_policy("heuristic"), "default", {folder!r}, None, plots=False, solve=False)
print(r["rows"][0]["jstar"])
"""


def no_solve_compiles_nothing(work: Path) -> Row:
    """``evaluate`` (no solving) on a cold cache with every J* shipped."""
    cache = work / "cache"
    cc, log = counting_compiler(work)
    proc = py(
        _COLD.format(folder=str(ROOT / "results" / "jstar")),
        cache,
        ROOT,
        CC=str(cc),
    )
    nlp = list((cache / "nlp").glob("*")) if (cache / "nlp").exists() else []
    calls = [line for line in (log.read_text().splitlines() if log.exists() else [])]
    # the env's kernel is compiled to drive the policy; the NLP must not be
    ok = proc.returncode == 0 and not nlp and len(calls) <= 1
    return Row(
        "evaluate (no solving) on a cold cache",
        ok,
        0,
        f"exit {proc.returncode}; NLP files: {len(nlp)}; compiler calls: {len(calls)} (kernel)",
    )


_FALLBACK = """
import warnings, gymnasium as gym, gearshift_env
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    env = gym.make("Gearshift-v0")
    env.reset(seed=0)
    env.step(env.action_space.sample())
print(env.unwrapped.sim.backend, len([w for w in caught if "reference" in str(w.message)]))
"""


def auto_backend_fallback(work: Path) -> Row:
    """``backend="auto"`` with a compiler that fails and with a cache that cannot be written
    (a path that is a file: even root cannot make a folder there)."""
    notes, ok = [], True
    blocked = work / "not-a-folder"
    blocked.write_text("")
    for label, cache, extra in (
        ("failing compiler", work / "cache", {"CC": "false"}),
        ("unwritable cache", blocked / "cache", {}),
    ):
        proc = py(_FALLBACK, cache, ROOT, **extra)
        words = proc.stdout.split()
        ok = ok and proc.returncode == 0 and words[:2] == ["reference", "1"]
        notes.append(f"{label}: {' '.join(words) or proc.stderr[-200:]}")
    return Row("backend=auto without a working build", ok, 0, "; ".join(notes))


F = Fault
FAULTS: dict[str, Fault] = {
    "writers": F(concurrent_writers, "two processes put one entry 150 times each, a third reads",
                 "every read whole (old or new), every write done"),
    "compile-once": F(compile_once, "four processes build the env's kernel on an empty cache",
                      "one compile, four users of it"),
    "kernel-truncated": F(lambda w: damaged_kernel(w, "truncated"),
                          "the kernel library cut in half",
                          "named, moved aside, rebuilt; J unchanged"),
    "kernel-altered": F(lambda w: damaged_kernel(w, "altered"), "one byte of the kernel flipped",
                        "named, moved aside, rebuilt; J unchanged"),
    "nlp-truncated": F(lambda w: damaged_nlp(w, "truncated"), "the NLP library cut in half",
                       "named, rebuilt; the solve as before"),
    "nlp-altered": F(lambda w: damaged_nlp(w, "altered"), "one byte of the NLP library flipped",
                     "named, rebuilt; the solve as before"),
    "out-suffix": F(solve_out_suffixes, "solve --out with and without .npz",
                    "the file at the path given, nothing else"),
    "jstar-corrupt": F(corrupt_jstar, "a single-path J* entry of a cache truncated",
                       "named; flagged without solving, re-solved to the same J*"),
    "kernel-compile-killed": F(lambda w: killed_compile(w, "kernel"),
                               "kill -9 while the kernel compiles", "no compiler left, rebuilt"),
    "nlp-compile-killed": F(lambda w: killed_compile(w, "nlp"), "kill -9 while the NLP compiles",
                            "no compiler left, rebuilt"),
    "solve-killed": F(killed_solve, "kill -9 of a solve", "nothing half-written, re-solved"),
    "no-solve": F(no_solve_compiles_nothing, "a cached-only J* lookup on an empty cache",
                  "None, nothing compiled"),
    "auto-backend": F(auto_backend_fallback, "backend=auto with no working compiler",
                      "the reference backend, said so"),
    "stale-key": F(stale_key, "edits of the store and the heuristic, then of a model equation",
                   "the code edits keep every key, the model's re-keys"),
    **TRAINING_FAULTS,
    **R.FAULTS,
    **PROVENANCE_FAULTS,
}  # fmt: skip


def run(name: str) -> Row:
    """Run one fault in a scratch folder of its own."""
    with scratch() as work:
        t0 = time.perf_counter()
        fault = FAULTS[name]
        row = fault.run(work)
        row.seconds = time.perf_counter() - t0
        row.injected, row.expected = fault.injected, fault.expected
        return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="*", choices=sorted(FAULTS), help="these faults only")
    parser.add_argument("--list", action="store_true", help="name the faults and stop")
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(FAULTS))
        return 0
    rows = []
    for name in args.only or FAULTS:
        print(f"fault {name} ...", file=sys.stderr, flush=True)
        rows.append(run(name))
        print(f"  {rows[-1]}", file=sys.stderr, flush=True)
    print(table(rows))
    if args.out:
        write_json(args.out, [asdict(r) for r in rows])
    return 0 if all(r.survived and r.data_lost == r.silent == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
