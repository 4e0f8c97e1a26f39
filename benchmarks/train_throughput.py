"""Training throughput: PPO's env-steps/s on ``GearshiftRandom-v0`` (one decision per
``--every`` env steps), the same network and batch for every learner, in one run:

* ``sb3``: stable-baselines3's PPO (torch, one thread) on the natively batched env (the
  compiled C step), ``n_steps`` one shift;
* ``jax-compiled``: the project's jitted PPO (``agents.jaxrl.ppo``) stepping the compiled C
  step from inside its program (``twin.compiled``: a host callback per env step);
* ``jax-twin``: the same PPO on the JAX twin (``twin.core``);
* ``rejax``: rejax's PPO (a maintained jitted learner) on the twin's gymnax interface
  (``twin.gymnax``, ``vmap``ped: every phase evaluated for every env), where rejax is installed.

Each row: the first iteration's time (compilation) and the env steps simulated per second over
``--iterations`` more. Env steps count the steps the shifts ran (a failed shift stops early).

    python benchmarks/train_throughput.py [--envs 1024] [--every 10] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model

ENV = {"randomize": True}


def _jax_row(name: str, args: argparse.Namespace) -> dict[str, Any]:
    import jax

    # lazy: an optional extra (jax or the rl extra), only for the learners timed
    from agents.jaxrl import ppo
    from gearshift_env.twin import compiled, core

    env = core.make_params(decision_every=args.every, **ENV)
    cfg = ppo.PpoConfig(
        num_envs=args.envs,
        hidden=args.hidden,
        epochs=args.epochs,
        minibatches=args.minibatches,
    )
    step = compiled.step if name == "jax-compiled" else core.step
    state = ppo.init(cfg, jax.random.key(0), env)
    run = jax.jit(lambda s: ppo.iteration(cfg, s, env, step))
    t0 = time.perf_counter()
    state, metrics = run(state)
    jax.block_until_ready(metrics)
    compile_s = time.perf_counter() - t0
    before, t0 = float(state.env_steps), time.perf_counter()
    for _ in range(args.iterations):
        state, metrics = run(state)
    jax.block_until_ready(metrics)
    seconds = time.perf_counter() - t0
    steps = float(state.env_steps) - before
    return {
        "learner": name,
        "compile_s": compile_s,
        "env_steps": steps,
        "seconds": seconds,
        "env_steps_per_s": steps / seconds,
        "success": float(metrics["success"]),
        "devices": 1,
    }


def _sb3_row(args: argparse.Namespace) -> dict[str, Any]:
    import torch
    from stable_baselines3 import PPO

    # lazy: an optional extra (jax or the rl extra), only for the learners timed
    from agents.vec_env import GearshiftSb3VecEnv

    torch.set_num_threads(1)
    venv = GearshiftSb3VecEnv(
        "GearshiftRandom-v0", args.envs, decision_every=args.every, **{"reward": "ranked"}
    )
    horizon = -(-400 // args.every)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=horizon,
        batch_size=args.envs * horizon // args.minibatches,
        n_epochs=args.epochs,
        policy_kwargs={"net_arch": list(args.hidden)},
        device="cpu",
        verbose=0,
        seed=0,
    )
    per_iteration = args.envs * horizon
    t0 = time.perf_counter()
    model.learn(per_iteration)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    model.learn(per_iteration * args.iterations, reset_num_timesteps=False)
    seconds = time.perf_counter() - t0
    steps = per_iteration * args.iterations * args.every  # decisions of every env steps
    return {
        "learner": "sb3",
        "compile_s": compile_s,
        "env_steps": float(steps),
        "seconds": seconds,
        "env_steps_per_s": steps / seconds,
        "devices": 1,
    }


def _rejax_row(args: argparse.Namespace) -> dict[str, Any] | None:
    try:
        import rejax
    except ImportError:
        return None
    import jax

    # lazy: an optional extra (jax or the rl extra), only for the learners timed
    from gearshift_env.twin.gymnax import GymnaxGearshift

    env = GymnaxGearshift(decision_every=args.every, **ENV)
    horizon = -(-400 // args.every)
    per_iteration = args.envs * horizon
    algo = rejax.PPO.create(
        env=env,
        env_params=env.default_params,
        num_envs=args.envs,
        num_steps=horizon,
        num_epochs=args.epochs,
        num_minibatches=args.minibatches,
        total_timesteps=per_iteration * (args.iterations + 1),
        eval_freq=per_iteration * (args.iterations + 2),
        agent_kwargs={"hidden_layer_sizes": list(args.hidden), "activation": "tanh"},
    )
    train = jax.jit(algo.train)
    t0 = time.perf_counter()
    jax.block_until_ready(train(jax.random.key(0)))  # compile and run
    total = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(train(jax.random.key(1)))
    seconds = time.perf_counter() - t0
    steps = per_iteration * (args.iterations + 1) * args.every  # vmapped envs autoreset
    return {
        "learner": "rejax",
        "compile_s": total - seconds,
        "env_steps": float(steps),
        "seconds": seconds,
        "env_steps_per_s": steps / seconds,
        "devices": 1,
        "rejax": rejax.__version__ if hasattr(rejax, "__version__") else "",
    }


def _widths(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(","))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument(
        "--hidden", type=lambda s: tuple(int(x) for x in s.split(",")), default=(64, 64)
    )
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--minibatches", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rows = []
    for make in (
        lambda: _sb3_row(args),
        lambda: _jax_row("jax-compiled", args),
        lambda: _jax_row("jax-twin", args),
        lambda: _rejax_row(args),
    ):
        row = make()
        if row is not None:
            rows.append(row)
            print(
                f"{row['learner']:>22}: {row['env_steps_per_s'] / 1e3:8.1f} k env-steps/s "
                f"(first iteration {row['compile_s']:.0f} s)",
                flush=True,
            )
    sb3 = next(r for r in rows if r["learner"] == "sb3")["env_steps_per_s"]
    for r in rows:
        r["ratio_to_sb3"] = r["env_steps_per_s"] / sb3
    report = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "config": {k: v for k, v in vars(args).items() if k != "out"},
        "rows": rows,
    }
    print(f"on {report['cpu']} ({report['cores']} cores):")
    for r in rows:
        print(f"  {r['learner']:>22}: {r['ratio_to_sb3']:6.1f} x SB3")
    if args.out:
        write_json(args.out, report)


if __name__ == "__main__":
    main()
