"""The compiled env step and the batched vector env against the Python reference."""

from __future__ import annotations

import itertools
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import gearshift_env  # noqa: F401
from baselines.heuristic import HeuristicPolicy, record_actions
from gearshift_env.kernel import IN, OUT
from gearshift_env.model.schedule import Schedule
from gearshift_env.simulator import Simulator

RANDOMISED = {"m_veh": 35_000.0, "grade": 0.008, "backlash_deg": 33.0, "w_e0": 150.0}


@pytest.fixture(scope="module")
def shift_actions() -> np.ndarray:
    """The heuristic controller's actions of one default shift (every phase, a success)."""
    actions, info = record_actions(
        gym.make("Gearshift-v0"), HeuristicPolicy(gym.make("Gearshift-v0")), seed=0
    )
    assert info["shift"]["success"]
    return np.array(actions, np.float32)


def _perturbed(actions: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``n`` variants: env 0 the actions themselves, the others noisy (some fail, some not)."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, 1.0, (len(actions), n, 3)) * np.linspace(0, 0.3, n)[None, :, None]
    return (actions[:, None, :] + noise).astype(np.float32)


def _close(a, b, rtol=1e-9, atol=1e-9):
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=rtol, atol=atol)


@pytest.mark.parametrize("scenario", [None, RANDOMISED])
def test_compiled_env_gives_the_reference_trajectory(shift_actions, scenario):
    """Same observations, rewards, ends and infos, step by step, to near machine precision."""
    for actions in (shift_actions, _perturbed(shift_actions, 3, 1)[:, 2]):
        fast = gym.make("Gearshift-v0", scenario=scenario, backend="compiled")
        ref = gym.make("Gearshift-v0", scenario=scenario, backend="reference")
        assert fast.unwrapped.sim.backend == "compiled"
        assert ref.unwrapped.sim.backend == "reference"
        o1, _ = fast.reset(seed=0)
        o2, _ = ref.reset(seed=0)
        np.testing.assert_array_equal(o1, o2)
        for a in actions:
            o1, r1, t1, tr1, i1 = fast.step(a)
            o2, r2, t2, tr2, i2 = ref.step(a)
            _close(o1, o2, atol=1e-6)  # float32 observations
            _close(r1, r2)
            assert (t1, tr1) == (t2, tr2)
            assert i1["phase"] == i2["phase"] and i1["limited"] == i2["limited"]
            _close(list(i1["state"].values()), list(i2["state"].values()))
            if t1:
                break
        s1, s2 = i1["shift"], i2["shift"]
        assert (s1["success"], s1["reason"]) == (s2["success"], s2["reason"])
        for key in ("J", "jerk", "fuel", "duration"):
            _close(s1[key], s2[key])
        for phase in s1["phases"]:
            for key, value in s1["phases"][phase].items():
                _close(value, s2["phases"][phase][key])


def test_kernel_blow_up_is_reported_as_a_failure_not_a_state():
    sim = Simulator(backend="compiled")
    sim.state.z[1] = -1.0  # negative intake pressure: the model's powers turn NaN
    report = sim.step(list(sim.state.u))
    assert report.finished and report.failure.startswith("numerical blow-up")
    assert sim.summary()["success"] is False
    assert report.cost == pytest.approx(sim.weights.failure)


def test_backend_choice_and_fallbacks():
    assert Simulator().backend == "compiled"
    event = Simulator(schedule=Schedule(mode="event"))
    assert event.backend == "reference" and "event" in event.backend_note
    odd = Simulator(dt=0.003)  # 0.7 s is not a whole number of 3 ms steps
    assert odd.backend == "reference" and "whole number" in odd.backend_note
    with pytest.raises(ValueError, match="does not apply"):
        Simulator(schedule=Schedule(mode="event"), backend="compiled")
    with pytest.raises(ValueError, match="invalid backend"):
        Simulator(backend="jit")


def test_pickled_compiled_env_continues_identically(shift_actions):
    env = gym.make("Gearshift-v0")
    env.reset(seed=0)
    for a in shift_actions[:180]:  # into the synchronisation phase
        env.step(a)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.sim.backend == "compiled"
    for a in shift_actions[180:260]:
        o1, r1, *_ = env.step(a)
        o2, r2, *_ = clone.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2


def test_kernel_layouts_are_consistent():
    assert IN["z"].start == 0 and OUT["z"].start == 0
    for layout in (IN, OUT):
        stops = sorted((s.start, s.stop) for s in layout.values())
        assert all(a[1] == b[0] for a, b in itertools.pairwise(stops))  # no gaps


@pytest.mark.parametrize(
    "mode, n",
    [(AutoresetMode.NEXT_STEP, 4), (AutoresetMode.SAME_STEP, 4), (AutoresetMode.NEXT_STEP, 75)],
)
def test_vector_env_matches_sync_vector_env(shift_actions, mode, n):
    """The batched env steps like SyncVectorEnv of the single env: the same observations,
    rewards, ends, autoresets and end-of-shift KPIs, with envs in different phases (75 envs:
    the kernel's blocks of SOA_BLOCK columns, full and partial, in several phases at once)."""
    actions = _perturbed(np.concatenate([shift_actions, shift_actions[:150]]), n, 0)
    actions[:, 3] = actions[::-1, 3]  # env 3 runs the shift backwards: an early failure
    vec = gym.make_vec(
        "Gearshift-v0", n, vectorization_mode="vector_entry_point", autoreset_mode=mode
    )
    sync = gym.make_vec(
        "Gearshift-v0", n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}
    )
    assert vec.metadata["autoreset_mode"] == mode
    o1, _ = vec.reset(seed=0)
    o2, _ = sync.reset(seed=0)
    np.testing.assert_array_equal(o1, o2)
    ends = {"success": 0, "failure": 0}
    for a in actions:
        o1, r1, t1, tr1, i1 = vec.step(a)
        o2, r2, t2, tr2, i2 = sync.step(a)
        assert vec.observation_space.contains(o1)
        _close(o1, o2, atol=1e-6)
        _close(r1, r2)
        np.testing.assert_array_equal(t1, t2)
        np.testing.assert_array_equal(tr1, tr2)
        assert list(i1["phase"]) == list(i2["phase"])
        _close(i1["time"], i2["time"])
        for key in i2["state"]:
            _close(i1["state"][key], i2["state"][key])
        end1 = i1 if mode == AutoresetMode.NEXT_STEP else i1.get("final_info", {})
        end2 = i2 if mode == AutoresetMode.NEXT_STEP else i2.get("final_info", {})
        if t1.any():
            m = end1["_shift"]
            np.testing.assert_array_equal(m, end2["_shift"])
            assert list(end1["shift"]["reason"][m]) == list(end2["shift"]["reason"][m])
            for key in ("success", "within_tolerance", "J", "jerk", "fuel", "duration"):
                _close(end1["shift"][key][m], end2["shift"][key][m])
            ends["success"] += int(end1["shift"]["success"][m].sum())
            ends["failure"] += int((~end1["shift"]["success"][m]).sum())
            if mode == AutoresetMode.SAME_STEP:
                for k in np.flatnonzero(i1["_final_obs"]):
                    _close(i1["final_obs"][k], i2["final_obs"][k], atol=1e-6)
    assert ends["success"] >= 1 and ends["failure"] >= 1  # both kinds of end were compared


def test_vector_env_randomised_pool_gives_each_scenario_its_single_env_shift(shift_actions):
    vec = gym.make_vec(
        "GearshiftRandom-v0", 3, vectorization_mode="vector_entry_point", scenario_pool=5
    ).unwrapped
    obs, _ = vec.reset(seed=3)
    scenarios = vec.scenarios
    assert len({tuple(s) for s in vec._pool["scenario"]}) == 5  # distinct draws
    singles = []
    for i in range(3):
        env = gym.make("Gearshift-v0")
        sc = dict(
            zip(
                ("i_g1", "i_g2", "w_e0", "m_veh", "grade", "backlash_deg"),
                scenarios[i],
                strict=True,
            )
        )
        o, _ = env.reset(options={"scenario": sc})
        np.testing.assert_array_equal(o, obs[i])
        singles.append(env)
    for a in shift_actions[:300]:
        o, r, *_ = vec.step(np.tile(a, (3, 1)))
        for i, env in enumerate(singles):
            oi, ri, *_ = env.step(a)
            _close(o[i], oi, atol=1e-6)
            _close(r[i], ri)


def test_vector_env_seeding_spaces_and_bad_input():
    vec = gym.make_vec(
        "GearshiftRandom-v0", 8, vectorization_mode="vector_entry_point", scenario_pool=16
    )
    assert vec.observation_space.shape == (8, 26) and vec.action_space.shape == (8, 3)
    a, _ = vec.reset(seed=1)
    b, _ = vec.reset(seed=1)
    c, _ = vec.reset(seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and vec.observation_space.contains(a)
    before = [x.copy() for x in vec.unwrapped._batch]
    for bad in (np.full((8, 3), np.nan), np.zeros((7, 3)), np.zeros(3)):
        with pytest.raises(ValueError):
            vec.step(bad)
    for x, y in zip(vec.unwrapped._batch, before, strict=True):  # nothing was stepped
        np.testing.assert_array_equal(x, y)
    _, rewards, term, trunc, info = vec.step(np.zeros((8, 3), np.float32))
    assert rewards.shape == term.shape == trunc.shape == (8,)
    assert all(info[f"_{k}"].all() for k in ("phase", "time", "jerk", "state"))
    for kwargs in (
        {"timing": "event"},
        {"scenario_pool": 0, "randomize": True},
        {"render_mode": "rgb_array"},
    ):
        with pytest.raises(ValueError):
            gym.make_vec("Gearshift-v0", 2, vectorization_mode="vector_entry_point", **kwargs)
    with pytest.raises(ValueError):
        gym.make_vec("Gearshift-v0", 0, vectorization_mode="vector_entry_point")


def test_vector_env_seeds_each_env_as_gymnasium_does():
    """An int seeds env i with seed + i, a list one seed per env; an env's draws depend on its
    own seed only (env 1 of seed=[0, 7, 9] draws what a batch of one seeded 7 draws), through
    the autoresets too; bad seeds are refused."""

    def drawn(seed, n, episodes=2):
        vec = gym.make_vec(
            "GearshiftRandom-v0", n, vectorization_mode="vector_entry_point", scenario_pool=64
        ).unwrapped
        vec.reset(seed=seed)
        rows = [vec._member.copy()]
        for _ in range(episodes - 1):  # whole shifts: every env resets once more
            vec._reset(np.ones(n, bool))
            rows.append(vec._member.copy())
        return np.array(rows)

    listed = drawn([0, 7, 9], 3)
    np.testing.assert_array_equal(listed[:, 1], drawn(7, 1)[:, 0])
    np.testing.assert_array_equal(listed[:, 2], drawn([9], 1)[:, 0])
    np.testing.assert_array_equal(drawn(5, 3), drawn([5, 6, 7], 3))
    assert not np.array_equal(listed, drawn([0, 1, 2], 3))
    vec = gym.make_vec("GearshiftRandom-v0", 3, vectorization_mode="vector_entry_point")
    for bad in ([0, 1], -1, 1.5, "0", [0, 1, "2"], True):
        with pytest.raises(ValueError, match="seed"):
            vec.reset(seed=bad)


def test_bench_command_runs_and_reports_every_peer(tmp_path):
    """``gearshift bench`` end to end at a tiny size (no timing is asserted: speed is measured
    by the benchmark itself, against peers in the same run)."""
    from gearshift_cli.main import main

    out = tmp_path / "bench.json"
    assert (
        main(
            [
                "bench",
                "--sizes",
                "8",
                "--shifts",
                "1",
                "--repeat",
                "1",
                "--no-sb3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    import json

    result = json.loads(out.read_text())
    assert set(result["single"]) == {"unwrapped", "gym.make"}
    row = result["batched"]["8"]
    assert all(row[k] > 0 for k in ("gearshift_batched", "gearshift_sync", "cartpole_vector"))
    assert result["memory"]["rss_mb"] > result["memory"]["rss_imports_mb"] > 0
    assert result["versions"]["gymnasium"] == gym.__version__


def test_gymnasium_vector_wrappers_accept_the_batched_env():
    """Gymnasium ships no vector-env checker; its vector wrappers read the autoreset mode and
    the info masks, so episode statistics over autoresets are the check here."""
    from gymnasium.wrappers.vector import ClipAction, RecordEpisodeStatistics

    n = 3
    vec = ClipAction(
        RecordEpisodeStatistics(
            gym.make_vec("Gearshift-v0", n, vectorization_mode="vector_entry_point")
        )
    )
    vec.reset(seed=0)
    returns, seen = np.zeros(n), 0
    for _ in range(600):  # full commands: each shift fails at the end of synchronisation
        _, rewards, _, _, info = vec.step(np.full((n, 3), 2.0))  # clipped to 1
        returns += rewards
        if "episode" in info:
            m = info["_episode"]
            _close(info["episode"]["r"][m], returns[m])
            assert np.all(info["episode"]["l"][m] == 250)
            returns[m], seen = 0.0, seen + int(m.sum())
    assert seen >= n


def _vector_unit() -> bool:
    """An x86_64 CPU with AVX2 or AVX-512 (the vector units glibc's libmvec serves)."""
    import platform
    from pathlib import Path

    if platform.machine() != "x86_64" or platform.libc_ver()[0] != "glibc":
        return False
    flags = Path("/proc/cpuinfo").read_text().split()
    return "avx2" in flags or "avx512f" in flags


@pytest.mark.skipif(not _vector_unit(), reason="no vector unit the kernel build supports")
def test_the_kernel_loops_call_vector_maths_and_the_scalar_build_does_not(monkeypatch):
    """The batched step's loops vectorise: the library calls libmvec's AVX2 or AVX-512
    versions of exp, log and expm1 (tanh's); the scalar build (GEARSHIFT_KERNEL=scalar) calls
    none."""
    from gearshift_env.kernel import step_kernel, vector_maths

    sim = gym.make("Gearshift-v0").unwrapped.sim
    args = (sim.params, sim.dt, sim.h_max, sim.h_lash, sim.scenario.form)
    maths = vector_maths(step_kernel(*args).path)
    wide = {u: f for u, f in maths.items() if u.startswith(("AVX2", "AVX-512"))}
    assert wide and all({"exp", "log", "expm1"} <= set(f) for f in wide.values()), maths
    monkeypatch.setenv("GEARSHIFT_KERNEL", "scalar")
    scalar = step_kernel(*args)
    assert not scalar.vectorise and vector_maths(scalar.path) == {}


def test_generated_loops_share_logs_compute_tanh_from_expm1_and_store_rows(tmp_path, monkeypatch):
    """``soa_loop``'s C: the three powers of one base take one log; tanh from one expm1 is as
    accurate as NumPy's for tiny, moderate and huge arguments; outputs from ``rows_from`` on are
    stored env by env; a selection of columns leaves the others untouched."""
    import ctypes

    import casadi as ca

    from gearshift_env.infra.codegen import compile_cached, native_cflags, soa_header, soa_loop

    x = ca.SX.sym("x", 2)
    base = 1.0 + x[0] * x[0]
    outs = [base**0.2838, base**2.3633, base**5.3517, ca.tanh(x[1]), x[0] + x[1]]
    f = ca.Function("f", [x], [ca.vertcat(*outs)], {"cse": True})
    code = soa_loop(f, "f_loop", rows_from=3)
    assert code.count("log(") == 1 and code.count("gs_tanh(") == code.count("tanh(") == 1
    driver = (
        "void run(long m, const long long* idx, long n, const double* in, double* out)"
        " { f_loop(m, idx, n, in, out); }\n"
    )
    source = tmp_path / "f.c"
    source.write_text(soa_header() + code + driver)
    monkeypatch.setenv("GEARSHIFT_CACHE", str(tmp_path / "cache"))
    lib = ctypes.CDLL(compile_cached(source, "f", native_cflags(), "test"))
    t = np.concatenate([[0.0, -0.0, 1e-300, -1e-12, 1e-8], np.linspace(-30, 30, 90), [400, -800]])
    n = len(t) + 3  # three columns left out
    cols = np.stack([np.linspace(-3, 3, n), np.concatenate([t, [0.5, 0.5, 0.5]])])
    idx = np.arange(len(t), dtype=np.int64)
    out = np.full((5, n), -7.0)
    lib.run(
        ctypes.c_long(len(t)),
        ctypes.c_void_p(idx.ctypes.data),
        ctypes.c_long(n),
        ctypes.c_void_p(cols.ctypes.data),
        ctypes.c_void_p(out.ctypes.data),
    )
    c, m = cols[:, : len(t)], len(t)
    b = 1.0 + c[0] ** 2
    np.testing.assert_allclose(out[:3, :m], [b**0.2838, b**2.3633, b**5.3517], rtol=1e-14)
    rows = out[3:].reshape(n, 2)  # outputs 3 and 4, env by env
    np.testing.assert_allclose(rows[:m, 0], np.tanh(c[1]), rtol=4e-16, atol=0)
    assert np.signbit(rows[1, 0]) and rows[2, 0] == 1e-300
    np.testing.assert_allclose(rows[:m, 1], c[0] + c[1], rtol=1e-15)
    assert (out[:3, m:] == -7.0).all() and (rows[m:] == -7.0).all()
