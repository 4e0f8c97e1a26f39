"""``gearshift jstar``: J* by a multistart, every start solved and kept, a certificate each."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from agents.evaluate import load_policy, run_episode
from agents.protocol import scenarios
from baselines.jstar import jstar, jstar_options
from baselines.multistart import multistart, solution_start, trajectory_start, write_start_table
from baselines.ocp import ShiftOcp, load_solution
from gearshift_cli.common import count
from gearshift_cli.options import Opt, add, values
from gearshift_env.infra import sweep

OPTS = (
    Opt("k", flag="--starts", help="starts per scenario"),
    Opt("jobs", parse=count(1), help="CPUs of the embedded Ray (default: all; 1: serial)"),
    Opt("address", help="Ray cluster to run on: auto or HOST:PORT (default: local)"),
    Opt("seed", help="seed of the drawn starts"),
)


def register(command: Any) -> None:
    p = command("jstar", "J* by a multistart, every start kept (resumable)")
    p.add_argument(
        "--scenarios",
        default="default",
        help="all, default, held-out (the up-shift's), downshift, coasting-upshift, "
        "FAMILY-default, FAMILY-held-out or a name",
    )
    add(p, multistart, OPTS)
    p.add_argument("--jstar-cache", default=None, help="solution folder (default ~/.cache)")
    p.add_argument("--from-policy", default=None, help="also start from this policy's rollout")
    p.add_argument(
        "--from-solution",
        nargs="+",
        default=(),
        metavar="FILE",
        help="also start from these solution files (each for the scenario it solves)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no per-start progress")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Multistart J* of protocol scenarios: every start solved and kept, a certificate each."""

    chosen = scenarios(args.scenarios)
    if args.k < 1:
        raise ValueError(f"invalid --starts {args.k}: must be >= 1")
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"invalid --jobs {args.jobs}: must be >= 1")
    spec = load_policy(args.from_policy) if args.from_policy else None
    previous = [load_solution(path) for path in args.from_solution]
    started = False  # one Ray session for every scenario's starts
    if args.address is not None or (args.jobs != 1 and sweep.available()):
        started = sweep.connect(args.address, args.jobs)
    bar = _SweepBar(len(chosen) * (args.k + (spec is not None)) + len(previous), args.quiet)
    failed = 0
    tables: dict[str, Any] = {}
    try:
        for name, sc in chosen:
            extra = []
            mine = [s for s in previous if s.scenario == sc]
            if mine or spec is not None:  # the NLP that reads extra starts onto its grid, once
                ocp = ShiftOcp(scenario=sc, options=jstar_options())
                extra += [solution_start(ocp, sol) for sol in mine]
            if spec is not None:
                import gymnasium as gym

                env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(sc))
                ep = run_episode(env, spec.make(env, jstar(sc, args.jstar_cache, solve=False)))
                extra.append(trajectory_start(spec.name, ocp, ep.t, ep.z, ep.u, ep.phase))

            def progress(tally: Any, cert: Any, name: str = name) -> None:
                bar.update(name, tally, cert)

            cert, _ = multistart(
                sc, folder=args.jstar_cache, extra=extra, progress=progress, **values(args, OPTS)
            )
            bar.finish_scenario()
            tables[name] = cert.records
            label = "certified" if cert.certified else "best known (not certified)"
            bar.write(
                f"{name}: J* {cert.best:.6g} {label}: {cert.succeeded}/{cert.starts} starts "
                f"succeeded, {cert.within_0p1} within 0.1 %, {cert.within_1} within 1 %, spread "
                f"{100 * cert.spread:.2f} % (best from {cert.best_start})"
            )
            failed += int(cert.succeeded == 0)
    finally:
        bar.close()
        if started:
            import ray

            ray.shutdown()
        if tables:
            where = write_start_table(args.jstar_cache, tables)
            print(f"every start's outcome: {where}")
    return 1 if failed else 0


class _SweepBar:
    """One progress bar for a sweep of several scenarios' starts: done/total, failed,
    resubmitted, and the current scenario's best J* (tqdm; lines where tqdm is missing)."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.total, self.quiet, self.offset, self.last = total, quiet, 0, 0
        self.bar: Any = None
        if not quiet:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="start", dynamic_ncols=True)
            except ImportError:
                pass

    def update(self, name: str, tally: Any, cert: Any) -> None:
        best = f"{cert.best:.6g}" if cert.succeeded else "-"
        self.last = tally.done + tally.failed
        info = f"{name}: best {best}, failed {tally.failed}, retried {tally.retried}"
        if self.bar is not None:
            self.bar.n = self.offset + self.last
            self.bar.set_postfix_str(info)
        elif not self.quiet:
            print(f"  {self.offset + self.last}/{self.total} starts, {info}", flush=True)

    def finish_scenario(self) -> None:
        self.offset += self.last
        self.last = 0

    def write(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line)
        else:
            print(line, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
