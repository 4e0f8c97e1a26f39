"""The ``gearshift`` command: every job of the project, each a sub-command (``--help`` of each).

Exit codes: 0 success; 1 a failed solve or evaluation (reported as such); 2 a usage or input
error (one line on stderr, no traceback); 130 interrupted (Ctrl-C, SIGTERM).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from gearshift_env.infra.files import write_json
from gearshift_env.model.scenario import FAMILIES

REPOSITORY = Path(__file__).resolve().parents[1]
SHIPPED_JSTAR = REPOSITORY / "results" / "jstar"  # the protocol's J* as the repository ships them
DESCRIPTION = """gearshift: a Gymnasium env of an engine-controlled truck gearshift with
driveline backlash, and the optimal-control solution of the same problem as the yardstick.

exit codes: 0 success, 1 a failed solve or evaluation, 2 a usage or input error, 130 interrupted
"""


def _scenario_arg(text: str) -> dict[str, Any]:
    """Parse ``key=value,key=value`` or a JSON object into scenario overrides."""
    text = text.strip()
    if text.startswith("{"):
        return dict(json.loads(text))
    out: dict[str, Any] = {}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            out[key.strip()] = value.strip()
    return out


def cmd_simulate(args: argparse.Namespace) -> int:
    """Simulate one shift with the heuristic controller (or zero/hold actions)."""
    import gymnasium as gym
    import numpy as np

    import gearshift_env  # noqa: F401  (registers the envs)
    from baselines.heuristic import HeuristicPolicy, run_episode
    from gearshift_env.observation import physical_to_action

    env = gym.make(
        "Gearshift-v0",
        timing=args.timing,
        scenario=args.scenario or None,
        render_mode="rgb_array",
    )
    inner: Any = env.unwrapped
    if args.policy == "heuristic":
        policy: Any = HeuristicPolicy(env)
    elif args.policy == "zero":

        def policy(info: dict[str, Any]) -> np.ndarray:
            return np.zeros(3, dtype=np.float32)
    else:  # hold the start controls: the open-loop response of the untouched engine

        def policy(info: dict[str, Any]) -> np.ndarray:
            u = [inner.sim.boundary.start.u[i] for i in range(3)]
            return physical_to_action(u, inner.params)

    if args.timing == "event":
        print(
            "gearshift: --timing event runs the minimum-time problem's schedule and scores the "
            "min-time cost (time and path violations, no jerk): its J is not comparable with "
            "the fixed timing's"
        )
    summary = run_episode(env, policy, seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from gearshift_env.render import draw_shift

    png = out / "shift.png"
    draw_shift(inner._history, inner.sim, path=str(png))
    summary["policy"] = args.policy
    summary["scenario"] = {
        k: getattr(inner.sim.scenario, k) for k in inner.sim.scenario.__dataclass_fields__
    }
    write_json(out / "summary.json", summary, default=float)
    print(f"{args.policy}: {_outcome(summary)}")
    print(
        f"  duration {summary['duration']:.3f} s, jerk {summary['jerk']:.4g}, "
        f"fuel {summary['fuel'] * 1e3:.3f} g, J {summary['J']:.4g}"
    )
    print(f"wrote {png} and {out / 'summary.json'}")
    return 0


def _stderr(line: str) -> None:
    """Progress of a long command, on stderr (stdout keeps the result)."""
    print(f"  {line}", file=sys.stderr, flush=True)


def _outcome(summary: dict[str, Any]) -> str:
    """One line on how a shift ended: failed and why, or completed and how well."""
    if not summary["success"]:
        return f"FAILED: {summary['reason']}"
    if summary.get("within_tolerance", True):
        return "shift completed, every boundary condition within its tolerance"
    return "shift completed; some boundary conditions outside their tolerance (they cost J)"


def cmd_solve(args: argparse.Namespace) -> int:
    """Solve one of the paper's OCPs for a scenario and print a summary."""
    from baselines.ocp import OcpOptions, ShiftOcp, save_solution
    from baselines.ocp.closure import closure_node, solve_searched
    from gearshift_env.model.scenario import scenario_from

    options = OcpOptions(
        problem=args.problem,
        delta=args.delta,
        compiled=not args.no_compile,
        hessian=args.hessian,
        transcription=args.transcription,
    )
    t0 = time.perf_counter()

    def progress(iteration: int, objective: float, violation: float) -> None:
        print(
            f"  iteration {iteration:4d}  objective {objective:12.6g}  violation {violation:8.1e}"
            f"  {time.perf_counter() - t0:6.1f} s",
            flush=True,
        )

    scenario = scenario_from(args.scenario or None)
    ocp = ShiftOcp(scenario=scenario, options=options, progress=None if args.quiet else progress)
    t0 = time.perf_counter()
    sol = solve_searched(ocp)
    st = sol.stats
    print(
        f"{args.problem}: status={st.status}, "
        f"iterations={sol.meta.get('total_iterations', st.iterations)}, "
        f"solve time={sol.meta.get('total_solve_time', st.solve_time):.1f} s "
        f"(build {st.build_time:.1f} s), max violation={st.max_violation:.2e}, "
        f"stationarity={st.stationarity:.1e} (objective scale {options.scale:g})"
    )
    for a in sol.meta.get("attempts", []):
        print(f"  {a['rung']}: {a['status']}, {a['iterations']} it, {a['solve_time']:.1f} s")
    node = closure_node(sol)
    print(
        "local minimum verified (no Hessian regularisation in the last iterations)"
        if st.verified
        else "not verified as a local minimum (the exact Hessian needed regularisation at the end)"
    )
    if node is not None and args.problem != "min-time":
        print(f"the lash closes at node {node} of the traverse")
    print(
        f"duration={sum(sol.durations):.3f} s {[round(d, 3) for d in sol.durations]}, "
        f"jerk={sol.jerk:.5g}, fuel={sol.fuel * 1e3:.4f} g, objective={sol.objective:.6g}"
    )
    if args.out:
        save_solution(sol, args.out)
        print(f"wrote {args.out}")
    return 0 if st.success else 1


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Solve the paper's problems and write its figures and Table 3."""
    from baselines.reproduce import reproduce, reproduce_family

    if args.family is not None:
        summary = reproduce_family(args.family, args.out)
    else:
        summary = reproduce(args.out or "out/reproduce")
    return 0 if all(s["success"] for s in summary["solves"].values()) else 1


def cmd_refresh(args: argparse.Namespace) -> int:
    """Bring the stale optima of a solution folder onto the current code (re-key or re-solve)."""
    from baselines.expert import refresh

    rows = refresh(args.folder)
    for r in rows:
        how = "re-keyed, unchanged" if r["rekeyed"] else f"re-solved, {r['iterations']} it"
        print(
            f"{r['stale']} -> {r['current']}: {r['status']}, {how}, "
            f"objective {r['objective_before']:.6g} -> {r['objective']:.6g}"
        )
    print(f"{len(rows)} stale solution(s) brought onto the current code in {args.folder}")
    return 0 if all(r["status"] == "Solve_Succeeded" for r in rows) else 1


def cmd_bench(args: argparse.Namespace) -> int:
    """Env throughput against peers measured in the same run; table + JSON."""
    from gearshift_cli.bench import run, table

    sizes = tuple(int(n) for n in args.sizes.split(","))
    result = run(
        sizes=sizes, shifts=args.shifts, repeat=args.repeat, sb3=not args.no_sb3, progress=_stderr
    )
    print(table(result))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_json(out, result)
        print(f"wrote {out}")
    return 0


def _gains_arg(path: str | None) -> dict[str, Any] | None:
    import dataclasses

    from baselines.tune import load_gains

    return None if path is None else dataclasses.asdict(load_gains(path))


def cmd_train(args: argparse.Namespace) -> int:
    """Train PPO or SAC (resumes the run in --out if it has checkpoints)."""
    from agents.train import TrainConfig, train

    config = TrainConfig(
        algo=args.algo,
        env_id=args.env,
        num_envs=args.num_envs,
        timesteps=args.timesteps,
        seed=args.seed,
        hyperparameters=json.loads(args.hyperparameters) if args.hyperparameters else {},
        checkpoint_every=args.checkpoint_every,
        reward_transform=None if args.reward_transform == "none" else args.reward_transform,
        bc_dataset=args.bc,
        bc_epochs=args.bc_epochs,
        residual=args.residual,
        residual_gains=_gains_arg(args.residual_gains),
        progress_bar=not args.no_progress,
        **{  # the residual's reach and interval default to TrainConfig's
            k: v
            for k, v in (
                ("residual_scale", args.residual_scale),
                ("residual_every", args.residual_every),
            )
            if v is not None
        },
    )
    command = ["gearshift", *sys.argv[1:]]
    if args.seeds is None:
        out = args.out or f"runs/{args.algo}-seed{args.seed}"
        path = train(config, out, command=command)
        return _report_run(Path(out), path)
    return _train_seeds(args, config, command)


def _report_run(out: Path, path: Any) -> int:
    card = json.loads((out / "run_card.json").read_text())
    print(f"{card['status']}: {card['timesteps_done']} steps, {card['wall_time_s']:.0f} s; {path}")
    return 0 if card["status"] == "finished" else 130


def _train_seeds(args: argparse.Namespace, config: Any, command: list[str]) -> int:
    """One Ray task per seed, one run folder each (``--out``/seedS, default runs/ALGO-seedS)."""
    from agents.train import train_task
    from gearshift_env.infra import sweep

    if len(set(args.seeds)) != len(args.seeds):
        raise ValueError(f"invalid --seeds {args.seeds}: each seed once")
    items = []
    for seed in args.seeds:
        out = f"{args.out}/seed{seed}" if args.out else f"runs/{args.algo}-seed{seed}"
        cfg = dataclasses.replace(config, seed=seed, progress_bar=False)
        items.append((cfg, out, command))
    tally = sweep.Tally(len(items))
    worst = 0
    for outcome in sweep.run(train_task, items, address=args.address, tally=tally):
        folder = Path(outcome.item[1])
        if outcome.error is not None:
            print(f"seed {outcome.item[0].seed} ({folder}) failed: {outcome.error}", flush=True)
            worst = 1
            continue
        print(f"seed {outcome.item[0].seed} ({folder}): ", end="")
        worst = max(worst, _report_run(folder, outcome.result))
        print(f"  {tally.done}/{tally.total} seeds done, {tally.retried} retried", flush=True)
    return worst


def cmd_tune(args: argparse.Namespace) -> int:
    """CMA-ES search of the heuristic's gains on training-pool scenarios (resumable)."""
    from baselines.tune import tune

    tune(
        args.out,
        generations=args.generations,
        n_scenarios=args.n_scenarios,
        pool_seed=args.pool_seed,
        seed=args.seed,
    )
    print(f"wrote {args.out}")
    return 0


def cmd_demonstrations(args: argparse.Namespace) -> int:
    """Optimal demonstrations over training scenarios, as a Minari dataset."""
    from agents.expert_data import (
        demonstration_scenarios,
        export_minari,
        record_demonstrations,
    )

    scenarios = demonstration_scenarios(args.n, args.pool_seed)
    demos, failed = record_demonstrations(
        scenarios,
        solve=not args.no_solve,
        jobs=args.jobs,
        address=args.address,
        progress=_stderr,
    )
    for sc, status in failed:
        print(f"J* not solved ({status}), left out: {sc}")
    dataset = export_minari(demos, args.out)
    print(
        f"{dataset.total_episodes} optimal episodes, {dataset.total_steps} steps "
        f"({len(failed)} scenarios left out); wrote {args.out}"
    )
    return 0


def cmd_jstar(args: argparse.Namespace) -> int:
    """Multistart J* of protocol scenarios: every start solved and kept, a certificate each."""
    from agents.evaluate import load_policy, run_episode, scenarios
    from baselines.multistart import multistart, trajectory_start
    from gearshift_env.infra import sweep

    chosen = scenarios(args.scenarios)
    if args.starts < 1:
        raise ValueError(f"invalid --starts {args.starts}: must be >= 1")
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"invalid --jobs {args.jobs}: must be >= 1")
    spec = load_policy(args.from_policy) if args.from_policy else None
    started = False  # one Ray session for every scenario's starts
    if args.address is not None or (args.jobs != 1 and sweep.available()):
        started = sweep.connect(args.address, args.jobs)
    bar = _SweepBar(len(chosen) * (args.starts + (spec is not None)), args.quiet)
    failed = 0
    tables: dict[str, Any] = {}
    try:
        for name, sc in chosen:
            extra = []
            if spec is not None:
                import gymnasium as gym

                from baselines.expert import jstar, jstar_options
                from baselines.ocp import ShiftOcp

                env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(sc))
                ep = run_episode(env, spec.make(env, jstar(sc, args.jstar_cache, solve=False)))
                ocp = ShiftOcp(scenario=sc, options=jstar_options())
                extra.append(trajectory_start(spec.name, ocp, ep.t, ep.z, ep.u, ep.phase))

            def progress(tally: Any, cert: Any, name: str = name) -> None:
                bar.update(name, tally, cert)

            cert, _ = multistart(
                sc,
                args.starts,
                args.jobs,
                args.jstar_cache,
                seed=args.seed,
                extra=extra,
                progress=progress,
                address=args.address,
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
            from baselines.multistart import write_start_table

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


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Score a policy on the evaluation protocol against J*."""
    from agents.evaluate import below_jstar, evaluate, load_policy, table

    spec = load_policy(args.policy, seed=args.seed)
    out = args.out or f"out/evaluate/{spec.name}"
    folder = args.jstar_cache or (SHIPPED_JSTAR if SHIPPED_JSTAR.is_dir() else None)
    result = evaluate(
        spec,
        args.scenarios,
        folder,
        out,
        plots=not args.no_plots,
        solve=args.solve,
        progress=_stderr,
    )
    print(table(result["rows"], result["summary"]))
    print(f"wrote {out}")
    for r in result["rows"]:
        if below_jstar(r):
            print(
                f"gearshift: {r['scenario']}: J {r['J']:.6g} below J* {r['jstar']:.6g}: that J* "
                f"is not the optimum; polish this policy's rollout into a start with "
                f"`gearshift jstar --scenarios {r['scenario']} --from-policy {args.policy}`"
            )
    unscored = [r["scenario"] for r in result["rows"] if not math.isfinite(r["jstar"])]
    if unscored:
        print(
            f"gearshift: {len(unscored)} scenario(s) not scored, no J* in {folder or 'the cache'}:"
            f" {unscored} (--solve solves them, up to 6 min each)"
        )
    return 1 if unscored else 0


class _Defaults(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults in ``--help``, except where there is none to show (None, off switches)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def _parser() -> argparse.ArgumentParser:
    from gearshift_env import __version__

    parser = argparse.ArgumentParser(
        prog="gearshift", description=DESCRIPTION, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"gearshift {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(
            name,
            help=text,
            description=text,
            formatter_class=_Defaults,
        )

    sim = command("simulate", "simulate one shift, write a plot and a JSON summary")
    sim.add_argument(
        "--policy", choices=["heuristic", "hold", "zero"], default="heuristic", help="controller"
    )
    sim.add_argument(
        "--timing",
        choices=["fixed", "event"],
        default="fixed",
        help="phase timing: fixed (the jerk problems) or event (min time, its own cost)",
    )
    sim.add_argument(
        "--scenario",
        type=_scenario_arg,
        default=None,
        help="overrides, e.g. 'm_veh=35000,grade=0.01' or a JSON object",
    )
    sim.add_argument("--seed", type=int, default=0, help="reset seed")
    sim.add_argument("--out", default="out/simulate", help="output folder")
    sim.set_defaults(func=cmd_simulate)
    solve = command("solve", "solve one of the paper's optimal control problems")
    solve.add_argument(
        "--problem",
        choices=["min-time", "min-jerk", "min-jerk-fuel"],
        default="min-jerk-fuel",
        help="the paper's problem",
    )
    solve.add_argument("--delta", type=float, default=None, help="fuel weight [1/g]")
    solve.add_argument("--scenario", type=_scenario_arg, default=None, help="as for simulate")
    solve.add_argument("--out", default=None, help="write the solution (.npz)")
    solve.add_argument(
        "--no-compile", action="store_true", help="evaluate the NLP in CasADi's VM (no C compiler)"
    )
    solve.add_argument(
        "--hessian",
        choices=["convex", "exact", "gauss-newton"],
        default="convex",
        help="the Hessian of the descent before the exact polish",
    )
    solve.add_argument(
        "--transcription",
        choices=["blocks", "whole"],
        default="blocks",
        help="derivatives from per-interval blocks, or CasADi's of the whole NLP (the reference)",
    )
    solve.add_argument("-q", "--quiet", action="store_true", help="no per-iteration progress")
    solve.set_defaults(func=cmd_solve)
    rep = command("reproduce", "the paper's Figs. 4, 6-10 and Table 3 (PNG + CSV; resumable)")
    rep.add_argument(
        "--out",
        default=None,
        help="output folder (resumable; default out/reproduce, with --family out/reproduce/FAMILY)",
    )
    rep.add_argument(
        "--family",
        choices=[f for f in FAMILIES if f != "upshift"],
        default=None,
        help="instead of the paper's figures: this family's min-time, min-jerk and "
        "min-jerk-fuel shifts, one figure (about 6 min)",
    )
    rep.set_defaults(func=cmd_reproduce)
    fresh = command("refresh", "bring a solution folder's stale optima onto the current code")
    fresh.add_argument("folder", help="a solution folder, e.g. results/jstar")
    fresh.set_defaults(func=cmd_refresh)
    bench = command("bench", "env throughput against Pendulum, CartPole, SyncVectorEnv")
    bench.add_argument("--sizes", default="64,256,1024,4096", help="batch sizes N")
    bench.add_argument("--shifts", type=int, default=10, help="shifts per single-env run")
    bench.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    bench.add_argument("--no-sb3", action="store_true", help="skip the SB3 frames/s runs")
    bench.add_argument("--out", default="out/bench/throughput.json", help="JSON file")
    bench.set_defaults(func=cmd_bench)
    tr = command("train", "train PPO or SAC on the batched env (resumable)")
    tr.add_argument("--algo", choices=["ppo", "sac"], default="ppo", help="algorithm")
    tr.add_argument("--timesteps", type=int, default=1_000_000, help="env steps")
    tr.add_argument("--seed", type=int, default=0, help="seed")
    tr.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="several seeds at once, as Ray tasks"
    )
    tr.add_argument("--address", default=None, help="Ray cluster for --seeds: auto or HOST:PORT")
    tr.add_argument("--out", default=None, help="run folder (default runs/ALGO-seedS)")
    tr.add_argument("--env", default="GearshiftRandom-v0", help="env id")
    tr.add_argument("--num-envs", type=int, default=None, help="batched envs (per-algo default)")
    tr.add_argument("--checkpoint-every", type=int, default=100_000, help="env steps")
    tr.add_argument(
        "--reward-transform",
        choices=["symlog", "scaled", "none"],
        default="scaled",
        help="what the learner sees of the reward (the env keeps the true cost)",
    )
    tr.add_argument("--hyperparameters", default=None, help="JSON overrides of the defaults")
    tr.add_argument("--bc", default=None, help="behaviour-clone from this dataset folder first")
    tr.add_argument("--bc-epochs", type=int, default=1000, help="epochs of --bc")
    tr.add_argument("--residual", default=None, help="learn a correction of this base (heuristic)")
    tr.add_argument(
        "--residual-gains", default=None, help="gains file of the heuristic base (gearshift tune)"
    )
    tr.add_argument("--residual-scale", type=float, default=None, help="residual reach")
    tr.add_argument("--residual-every", type=int, default=None, help="env steps per decision")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_train)
    tune = command("tune", "tune the heuristic's gains by CMA-ES (resumable)")
    tune.add_argument("--out", default="out/tune/heuristic-tuned.json", help="gains file")
    tune.add_argument("--generations", type=int, default=220, help="CMA-ES generations")
    tune.add_argument("--n-scenarios", type=int, default=16, help="training-pool scenarios")
    tune.add_argument("--pool-seed", type=int, default=7, help="seed of the training pool")
    tune.add_argument("--seed", type=int, default=0, help="seed of the search")
    tune.set_defaults(func=cmd_tune)
    demo = command("demonstrations", "OCP demonstrations as a Minari dataset")
    demo.add_argument("--n", type=int, default=24, help="training-pool scenarios")
    demo.add_argument("--pool-seed", type=int, default=0, help="seed of the training pool")
    demo.add_argument("--out", default="out/expert", help="dataset folder")
    demo.add_argument("--no-solve", action="store_true", help="use only the J* cached so far")
    demo.add_argument(
        "--jobs", type=int, default=None, help="CPUs of the embedded Ray (default: all; 1: serial)"
    )
    demo.add_argument("--address", default=None, help="Ray cluster: auto or HOST:PORT")
    demo.set_defaults(func=cmd_demonstrations)
    js = command("jstar", "J* by a multistart, every start kept (resumable)")
    js.add_argument(
        "--scenarios",
        default="default",
        help="all, default, held-out (the up-shift's), downshift, coasting-upshift, "
        "FAMILY-default, FAMILY-held-out or a name",
    )
    js.add_argument("--starts", type=int, default=16, help="starts per scenario")
    js.add_argument(
        "--jobs", type=int, default=None, help="CPUs of the embedded Ray (default: all; 1: serial)"
    )
    js.add_argument(
        "--address", default=None, help="Ray cluster to run on: auto or HOST:PORT (default: local)"
    )
    js.add_argument("--jstar-cache", default=None, help="solution folder (default ~/.cache)")
    js.add_argument("--from-policy", default=None, help="also start from this policy's rollout")
    js.add_argument("--seed", type=int, default=0, help="seed of the drawn starts")
    js.add_argument("-q", "--quiet", action="store_true", help="no per-start progress")
    js.set_defaults(func=cmd_jstar)
    ev = command("evaluate", "score a policy against J* on the evaluation protocol")
    ev.add_argument(
        "policy",
        help="model path, gains file (gearshift tune), heuristic, ocp-replay, "
        "shrinking-horizon, random",
    )
    ev.add_argument(
        "--scenarios",
        default="all",
        help="protocol part: all, default, held-out (the up-shift's), downshift, "
        "coasting-upshift, FAMILY-default, FAMILY-held-out or a name",
    )
    ev.add_argument("--out", default=None, help="folder (default out/evaluate/POLICY)")
    ev.add_argument(
        "--jstar-cache",
        default=None,
        help="J* folder (default: the shipped results/jstar, else ~/.cache/gearshift/solutions)",
    )
    ev.add_argument("--seed", type=int, default=0, help="seed of the random policy")
    ev.add_argument("--no-plots", action="store_true", help="no overlay plots")
    ev.add_argument(
        "--solve",
        action="store_true",
        help="solve a J* missing from the folder into it (up to 6 min each) instead of flagging it",
    )
    ev.set_defaults(func=cmd_evaluate)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``gearshift`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (
        ValueError,
        FileNotFoundError,
        IsADirectoryError,
        PermissionError,
        ConnectionError,
    ) as exc:
        print(f"gearshift: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a build that failed: the compiler's own message follows
        print(f"gearshift: failed: {str(exc).strip()}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("gearshift: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    first = text.splitlines()[0]
    return first if first == text else f"{first} (...)"


if __name__ == "__main__":
    raise SystemExit(main())
