"""Benchmark of the multistart on Ray against the serial path, in the same run.

The default scenario's J* multistart of ``--starts`` starts (default 16), solved once in this
process one start after the other (``jobs=1``) and once as Ray tasks on an embedded Ray with
``--cpus`` CPUs (default 2), each into an empty starts folder of its own (so both solve every
start, nothing is read from a cache). Reported: both wall times, the speed-up, whether both
found the same solutions to the bit, Ray's own cost per task (a task that does nothing, timed
over ``--probe`` tasks) beside the mean cost of one start, and from those two measured numbers
the wall time of a certified J* for a pool of 1,000 scenarios (16 starts each) on 1, 8 and 64
nodes of this machine's kind.

    python benchmarks/sweep.py [--starts 16] [--cpus 2] [--out results/benchmarks/sweep.json]

Run it on a quiet machine: both paths use every core they are given.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from baselines.multistart import multistart, stored_starts
from gearshift_env.infra import sweep
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model

POOL, POOL_STARTS, NODES = 1000, 16, (1, 8, 64)


def nothing(i: int) -> int:
    """A task that does nothing: what Ray itself costs per task."""
    return i


def _solve_all(starts: int, jobs: int, folder: Path) -> tuple[float, dict[str, np.ndarray]]:
    t0 = time.perf_counter()
    cert, _ = multistart(
        None, starts, jobs, folder / "jstar", starts_folder=folder / "starts", progress=None
    )
    wall = time.perf_counter() - t0
    points = {
        name: np.concatenate([p.z.ravel() for p in sol.phases])
        for name, sol in stored_starts(folder / "starts").items()
    }
    print(f"  jobs={jobs}: {wall:.0f} s, best {cert.best:.6g}, {cert.succeeded} succeeded")
    return wall, points


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--starts", type=int, default=16)
    parser.add_argument("--cpus", type=int, default=2)
    parser.add_argument("--probe", type=int, default=500, help="empty tasks timed")
    parser.add_argument("--out", default=None, help="JSON file")
    parser.add_argument(
        "--keep", default=None, help="copy the Ray run's starts into this starts folder"
    )
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory() as tmp:
        print(f"serial, {args.starts} starts", flush=True)
        serial, a = _solve_all(args.starts, 1, Path(tmp) / "serial")
        print(f"Ray, {args.cpus} CPUs", flush=True)
        started = sweep.connect(None, args.cpus)
        try:
            parallel, b = _solve_all(args.starts, args.cpus, Path(tmp) / "ray")
            t0 = time.perf_counter()
            list(sweep.run(nothing, list(range(args.probe))))
            overhead = (time.perf_counter() - t0) / args.probe
            if args.keep:
                Path(args.keep).mkdir(parents=True, exist_ok=True)
                for f in (Path(tmp) / "ray" / "starts").glob("start-*"):
                    shutil.copy(f, Path(args.keep) / f.name)
        finally:
            if started:
                import ray

                ray.shutdown()
    same = a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    task = serial / args.starts
    pool: dict[str, float] = {}
    for nodes in NODES:  # every node as this machine: cpus workers, each start costs `task`
        workers = nodes * args.cpus
        tasks = POOL * POOL_STARTS
        pool[f"{nodes}"] = (
            tasks * (task + overhead) / (workers * parallel_efficiency(serial, parallel, args.cpus))
        )
    result: dict[str, Any] = {
        "cpu": cpu_model(),
        "starts": args.starts,
        "cpus": args.cpus,
        "serial_s": serial,
        "ray_s": parallel,
        "speedup": serial / parallel,
        "same_solutions": same,
        "task_s": task,
        "ray_overhead_ms_per_task": 1e3 * overhead,
        "pool": {
            "scenarios": POOL,
            "starts": POOL_STARTS,
            "hours_by_nodes": {k: v / 3600 for k, v in pool.items()},
        },
    }
    print(
        f"{cpu_model()}: serial {serial:.0f} s, Ray on {args.cpus} CPUs {parallel:.0f} s, "
        f"speed-up {serial / parallel:.2f}x, same solutions: {same}; one start {task:.1f} s, "
        f"Ray's cost per task {1e3 * overhead:.2f} ms"
    )
    for k, v in pool.items():
        print(f"  1,000 scenarios x 16 starts on {k} node(s): {v / 3600:.1f} h")
    if args.out:
        write_json(args.out, result)
    return 0


def parallel_efficiency(serial: float, parallel: float, cpus: int) -> float:
    """The measured speed-up per CPU (1: perfect), which a node of this kind keeps."""
    return min(1.0, serial / parallel / cpus)


if __name__ == "__main__":
    raise SystemExit(main())
