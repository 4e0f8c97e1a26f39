"""``gearshift bench``: env throughput, each figure a ratio against a peer run in the same process.

* single env: one ``Gearshift-v0`` step (compiled, and the Python reference) against one
  ``Pendulum-v1`` step, both unwrapped and through ``gym.make``, pre-recorded actions (the
  heuristic controller's shift for Gearshift, so every phase counts in its real share);
* batched: env-steps/s of the natively batched env at N = 64 ... 4096 over whole shifts,
  against ``SyncVectorEnv`` of the same env and Gymnasium's natively vectorised CartPole-v1;
* memory: the resident set of a fresh process stepping the batched env at the largest N;
* SB3: PPO and SAC frames per second on ``Gearshift-v0`` against the same algorithm and
  hyperparameters on ``Pendulum-v1`` (with the ``rl`` extra installed).

Best of ``repeat`` runs; one torch thread; results as a table and as JSON (``--out``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.heuristic import HeuristicPolicy, record_actions
from gearshift_env.infra.machine import cpu_model, versions
from gearshift_env.kernel import build_target, step_kernel, vector_maths

SIZES = (64, 256, 1024, 4096)


def _best(run: Callable[[], float], repeat: int) -> float:
    return min(run() for _ in range(repeat))


def _interleaved(runs: Mapping[str, Callable[[], float]], repeat: int) -> dict[str, float]:
    """The best of ``repeat`` rounds of each run, every round timing each run once in turn: a
    slow spell of a shared machine falls on all of them, not on one side of a ratio."""
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeat):
        for name, run in runs.items():
            best[name] = min(best[name], run())
    return best


def _time_single(env: gym.Env, actions: np.ndarray, episode: int) -> float:
    """Seconds per step over ``actions``, resetting every ``episode`` steps (not timed apart)."""
    env.reset(seed=0)
    t0 = time.perf_counter()
    for k, a in enumerate(actions):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc or (k + 1) % episode == 0:
            env.reset()
    return (time.perf_counter() - t0) / len(actions)


def shift_actions() -> np.ndarray:
    """The heuristic controller's actions of one default shift."""

    env = gym.make("Gearshift-v0")
    actions, _ = record_actions(env, HeuristicPolicy(env), seed=0)
    return np.array(actions, np.float32)


def bench_single(shift: np.ndarray, shifts: int, repeat: int) -> dict[str, Any]:
    """Microseconds per step of Gearshift-v0 (compiled, reference) and Pendulum-v1."""
    gear = np.tile(shift, (shifts, 1))
    pend = np.random.default_rng(0).uniform(-2, 2, (len(gear), 1)).astype(np.float32)
    rows: dict[str, Any] = {}
    for label, unwrap in (("unwrapped", True), ("gym.make", False)):

        def make(env_id: str, unwrap: bool = unwrap, **kwargs: Any) -> gym.Env:
            env = gym.make(env_id, **kwargs)
            return env.unwrapped if unwrap else env

        runs = {"pendulum": partial(_time_single, make("Pendulum-v1"), pend, 200)}
        for backend in ("compiled", "reference"):
            env = make("Gearshift-v0", backend=backend)
            runs[backend] = partial(_time_single, env, gear, len(shift))
        best = _interleaved(runs, repeat)
        row = {"pendulum_us": 1e6 * best["pendulum"]}
        for backend in ("compiled", "reference"):
            row[f"gearshift_{backend}_us"] = 1e6 * best[backend]
            row[f"ratio_{backend}"] = best[backend] / best["pendulum"]
        rows[label] = row
    return rows


def _time_vector(env: Any, actions: np.ndarray, steps: int) -> float:
    env.reset(seed=0)
    t0 = time.perf_counter()
    for k in range(steps):
        env.step(actions[k % len(actions)])
    return steps * env.num_envs / (time.perf_counter() - t0)


def bench_batched(shift: np.ndarray, sizes: tuple[int, ...], repeat: int) -> dict[str, Any]:
    """Env-steps/s of the batched env, SyncVectorEnv of it, and CartPole's vector env."""
    rows: dict[str, Any] = {}
    rng = np.random.default_rng(0)
    for n in sizes:
        # every env drives the heuristic shift with its own small noise: all phases, some fail
        noise = rng.normal(0.0, 0.02, (len(shift), n, 3))
        actions = (shift[:, None, :] + noise).astype(np.float32)
        vec = gym.make_vec("Gearshift-v0", n, vectorization_mode="vector_entry_point")
        batched = _best(partial(_time_vector, vec, actions, len(shift)), repeat)
        scalar = _scalar_kernel_rate(n, actions, len(shift), repeat)
        sync = gym.make_vec("Gearshift-v0", n, vectorization_mode="sync")
        sync_steps = max(5, 20_000 // n)
        sync_rate = _time_vector(sync, actions, sync_steps)
        sync.close()
        cart = gym.make_vec("CartPole-v1", n, vectorization_mode="vector_entry_point")
        cart_actions = rng.integers(0, 2, (200, n))
        cart_rate = _best(partial(_time_vector, cart, cart_actions, 200), repeat)
        rows[str(n)] = {
            "gearshift_batched": batched,
            "gearshift_batched_scalar_kernel": scalar,
            "ratio_to_scalar_kernel": batched / scalar,
            "gearshift_sync": sync_rate,
            "cartpole_vector": cart_rate,
            "ratio_to_sync": batched / sync_rate,
            "ratio_to_cartpole": batched / cart_rate,
        }
    return rows


def _scalar_kernel_rate(n: int, actions: np.ndarray, steps: int, repeat: int) -> float:
    """Env-steps/s of the batched env on the scalar build of its kernel (same C, loops left
    scalar: ``GEARSHIFT_KERNEL=scalar``)."""
    before = os.environ.get("GEARSHIFT_KERNEL")
    os.environ["GEARSHIFT_KERNEL"] = "scalar"
    try:
        vec = gym.make_vec("Gearshift-v0", n, vectorization_mode="vector_entry_point")
        return _best(partial(_time_vector, vec, actions, steps), repeat)
    finally:
        if before is None:
            os.environ.pop("GEARSHIFT_KERNEL")
        else:
            os.environ["GEARSHIFT_KERNEL"] = before


def kernel_build() -> dict[str, Any]:
    """What the env's kernel was built for and which vector maths its loops call."""

    sim = gym.make("Gearshift-v0").unwrapped.sim  # type: ignore[attr-defined]
    kernel = step_kernel(sim.params, sim.dt, sim.h_max, sim.h_lash, sim.scenario.form)
    return {
        "cpu": cpu_model(),
        "target": build_target(),
        "vector_maths": vector_maths(kernel.path),
    }


def bench_memory(n: int) -> dict[str, float]:
    """Peak resident set [MB] of a fresh process after its imports and after stepping N envs.

    Read from ``VmHWM`` in /proc (``getrusage``'s maxrss would include the parent's, which a
    child inherits across fork and exec).
    """
    code = (
        "import numpy as np, gymnasium as gym, gearshift_env\n"
        "def hwm():\n"
        "    for line in open('/proc/self/status'):\n"
        "        if line.startswith('VmHWM'):\n"
        "            return float(line.split()[1]) / 1024\n"
        "before = hwm()\n"
        f"v = gym.make_vec('GearshiftRandom-v0', {n}, vectorization_mode='vector_entry_point')\n"
        "v.reset(seed=0)\n"
        f"for _ in range(400): v.step(np.zeros(({n}, 3), np.float32))\n"
        "print(before, hwm())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    return {"num_envs": n, "rss_imports_mb": float(out[0]), "rss_mb": float(out[1])}


def bench_sb3(ppo_steps: int, sac_steps: int) -> dict[str, Any]:
    """Frames per second of SB3 PPO and SAC (default hyperparameters) on both envs."""
    import torch
    from stable_baselines3 import PPO, SAC

    torch.set_num_threads(1)
    rows: dict[str, Any] = {}
    runs: list[tuple[Any, int, dict[str, Any]]] = [
        (PPO, ppo_steps, {}),
        (SAC, sac_steps, {"learning_starts": 100}),
    ]
    for algo, steps, kwargs in runs:
        fps = {}
        for env_id in ("Pendulum-v1", "Gearshift-v0"):
            model = algo("MlpPolicy", gym.make(env_id), seed=0, device="cpu", **kwargs)
            t0 = time.perf_counter()
            model.learn(total_timesteps=steps)
            fps[env_id] = model.num_timesteps / (time.perf_counter() - t0)
        rows[algo.__name__] = {
            "steps": steps,
            "pendulum_fps": fps["Pendulum-v1"],
            "gearshift_fps": fps["Gearshift-v0"],
            "ratio": fps["Gearshift-v0"] / fps["Pendulum-v1"],
        }
    return rows


def run(
    sizes: tuple[int, ...] = SIZES,
    shifts: int = 10,
    repeat: int = 3,
    sb3: bool = True,
    ppo_steps: int = 4096,
    sac_steps: int = 1000,
    progress: Callable[[str], None] = lambda line: None,
) -> dict[str, Any]:
    """All the benchmarks; the returned dict is what ``--out`` writes. ``progress`` is told
    which part starts."""
    progress("the heuristic's shift, the kernel's build")
    shift = shift_actions()
    result: dict[str, Any] = {"versions": versions(), "steps_per_shift": len(shift)}
    result["kernel"] = kernel_build()
    progress(f"single env against Pendulum-v1 (best of {repeat})")
    result["single"] = bench_single(shift, shifts, repeat)
    progress(f"batched env at N = {', '.join(map(str, sizes))} (best of {repeat})")
    result["batched"] = bench_batched(shift, sizes, repeat)
    progress("memory")
    result["memory"] = bench_memory(max(sizes))
    if sb3:
        progress("SB3 PPO and SAC frames/s")
        try:
            result["sb3"] = bench_sb3(ppo_steps, sac_steps)
        except ImportError as exc:
            result["sb3"] = {"skipped": f"needs the rl extra ({exc})"}
    return result


def table(result: dict[str, Any]) -> str:
    """The results as Markdown tables (the README shows them)."""
    lines = [
        "| single env, us per step | Pendulum-v1 | Gearshift-v0 compiled | ratio | "
        "Gearshift-v0 reference | ratio |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label, r in result["single"].items():
        lines.append(
            f"| {label} | {r['pendulum_us']:.1f} | {r['gearshift_compiled_us']:.1f} | "
            f"{r['ratio_compiled']:.2f} | {r['gearshift_reference_us']:.1f} | "
            f"{r['ratio_reference']:.1f} |"
        )
    lines += [
        "",
        "| N | batched Gearshift-v0, env-steps/s | scalar kernel | ratio | SyncVectorEnv | "
        "ratio | CartPole-v1 vector | ratio |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n, r in result["batched"].items():
        lines.append(
            f"| {n} | {r['gearshift_batched']:,.0f} | "
            f"{r['gearshift_batched_scalar_kernel']:,.0f} | {r['ratio_to_scalar_kernel']:.2f} | "
            f"{r['gearshift_sync']:,.0f} | "
            f"{r['ratio_to_sync']:.0f} | {r['cartpole_vector']:,.0f} | "
            f"{r['ratio_to_cartpole']:.2f} |"
        )
    m = result["memory"]
    lines += [
        "",
        f"Memory: {m['rss_mb']:.0f} MB resident with N = {m['num_envs']} "
        f"({m['rss_imports_mb']:.0f} MB after the imports).",
    ]
    sb3 = result.get("sb3", {})
    if "skipped" in sb3:
        lines += ["", f"SB3: skipped ({sb3['skipped']})."]
    elif sb3:
        lines += [
            "",
            "| SB3, frames/s | steps | Pendulum-v1 | Gearshift-v0 | ratio |",
            "|---|---:|---:|---:|---:|",
        ]
        for algo, r in sb3.items():
            lines.append(
                f"| {algo} | {r['steps']} | {r['pendulum_fps']:.0f} | {r['gearshift_fps']:.0f} | "
                f"{r['ratio']:.2f} |"
            )
    k = result.get("kernel")
    if k is not None:
        maths = "; ".join(f"{u}: {', '.join(f)}" for u, f in k["vector_maths"].items()) or "none"
        lines += ["", f"Kernel: {k['cpu']}, built for {k['target']}, vector maths: {maths}."]
    v = result["versions"]
    lines += ["", "Versions: " + ", ".join(f"{k} {v[k]}" for k in v)]
    return "\n".join(lines)
