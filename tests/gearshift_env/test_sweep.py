"""Sweeps on a real Ray cluster on this machine: a head and a second node (``ray.cluster_utils``).

The tasks are real NLP solves through the project's transcription and store
(``sweep_tasks.py``); a multistart of the gearshift OCP itself on the cluster is the
``slow`` test at the end.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray")

from gearshift_env.infra import sweep
from tests.gearshift_env import sweep_tasks
from tests.root import ROOT

TARGETS = (0.8, 1.0, 1.2, 1.5)


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster

    before = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(ROOT)  # the workers import tests.gearshift_env.sweep_tasks
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    yield c
    c.shutdown()
    if before is None:
        os.environ.pop("PYTHONPATH", None)
    else:
        os.environ["PYTHONPATH"] = before


def _items(folder: Path, hold: float = 0.0) -> list[tuple[str, float, float]]:
    return [(str(folder), t, hold) for t in TARGETS]


def _serial(tmp_path: Path) -> list[np.ndarray]:
    return [sweep_tasks.solve(item) for item in _items(tmp_path / "serial")]


def _started(folder: Path) -> list[Path]:
    return sorted(folder.glob("started-*"))


def test_a_sweep_on_the_cluster_gives_the_serial_solutions_to_the_bit(cluster, tmp_path):
    tally = sweep.Tally(len(TARGETS))
    got = {
        o.item[1]: o.result
        for o in sweep.run(
            sweep_tasks.solve, _items(tmp_path / "ray"), cluster.address, tally=tally
        )
    }
    assert (tally.done, tally.failed, tally.retried) == (len(TARGETS), 0, 0)
    for t, x in zip(TARGETS, _serial(tmp_path), strict=True):
        assert np.array_equal(got[t], x)
    # the workers compute with one thread each
    assert {o.result for o in sweep.run(sweep_tasks.threads, [0, 1], cluster.address)} == {"1"}


def test_a_killed_worker_is_retried_and_nothing_is_lost(cluster, tmp_path):
    """The worker of the first task to start is killed (SIGKILL) while it solves: the task is
    submitted again, the sweep ends with every solution, equal to the serial ones, and no
    partial file."""
    folder = tmp_path / "ray"
    killed: list[int] = []

    def kill_first_worker() -> None:
        deadline = time.monotonic() + 60
        while not _started(folder) and time.monotonic() < deadline:
            time.sleep(0.05)
        pid = int(_started(folder)[0].name.rsplit("-", 1)[1])
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    killer = threading.Thread(target=kill_first_worker)
    killer.start()
    tally = sweep.Tally(len(TARGETS))
    got = {
        o.item[1]: o.result
        for o in sweep.run(sweep_tasks.solve, _items(folder, 2.0), cluster.address, tally=tally)
    }
    killer.join()
    assert killed and tally.retried >= 1 and tally.failed == 0 and tally.done == len(TARGETS)
    for t, x in zip(TARGETS, _serial(tmp_path), strict=True):
        assert got[t] is not None and np.array_equal(got[t], x)
    assert not list(folder.rglob("*.tmp")) and len(list(folder.glob("di-*.npy"))) == len(TARGETS)


def test_a_rerun_after_an_interrupt_solves_nothing_twice(cluster, tmp_path):
    """The sweep is stopped after its first finished task (what still runs is cancelled); the
    same sweep again solves only what had not finished, and every solution is the serial one."""
    folder = tmp_path / "ray"
    first = None
    for outcome in sweep.run(sweep_tasks.solve, _items(folder, 1.0), cluster.address):
        first = outcome.item[1]
        break  # as Ctrl-C does: the generator's cleanup cancels the running tasks
    assert first is not None and (folder / f"di-{first:g}.npy").exists()
    got = {
        o.item[1]: o.result for o in sweep.run(sweep_tasks.solve, _items(folder), cluster.address)
    }
    assert len(list(folder.glob(f"started-{first:g}-*"))) == 1  # not solved again
    for t, x in zip(TARGETS, _serial(tmp_path), strict=True):
        assert np.array_equal(got[t], x)
    assert not list(folder.rglob("*.tmp"))


def test_the_local_default_starts_its_own_ray_beside_a_running_cluster(cluster):
    """Without an address a sweep runs on a Ray of its own, even where a cluster runs on this
    machine (Ray would otherwise join it and refuse the CPU count)."""
    assert [o.result for o in sweep.run(sweep_tasks.threads, [0], cpus=1)] == ["1"]


def test_an_address_without_a_cluster_is_a_clear_error():
    with pytest.raises(ConnectionError, match="no Ray cluster at 127.0.0.1:9"):
        sweep.connect("127.0.0.1:9")
    with pytest.raises(ValueError, match="'auto' or HOST:PORT"):
        sweep.connect("nowhere")


def test_training_seeds_run_as_tasks_with_a_run_folder_each(cluster, tmp_path):
    """``gearshift train --seeds 0 1 --address``: one run folder per seed, each finished, its
    card saying the seed and the Ray node it ran on; the same command again trains no further."""
    pytest.importorskip("stable_baselines3")
    import json

    from gearshift_cli.main import main

    args = ["train", "--algo", "ppo", "--env", "Gearshift-v0", "--num-envs", "2"]
    args += ["--hyperparameters", '{"n_steps": 64, "batch_size": 64, "n_epochs": 1}']
    args += ["--timesteps", "128", "--checkpoint-every", "64", "--out", str(tmp_path)]
    args += ["--seeds", "0", "1", "--address", cluster.address]
    assert main(args) == 0
    cards = [json.loads((tmp_path / f"seed{s}" / "run_card.json").read_text()) for s in (0, 1)]
    assert [c["config"]["seed"] for c in cards] == [0, 1]
    assert all(c["status"] == "finished" and c["timesteps_done"] >= 128 for c in cards)
    assert all(c["last_session"]["ray_node"] for c in cards)
    assert main(args) == 0
    again = [json.loads((tmp_path / f"seed{s}" / "run_card.json").read_text()) for s in (0, 1)]
    assert [c["timesteps_done"] for c in again] == [c["timesteps_done"] for c in cards]


@pytest.mark.slow
def test_a_gearshift_multistart_on_the_cluster_is_the_serial_one(cluster, tmp_path):
    """Two starts of the default J* multistart, serially and on the cluster: the same
    solutions to the bit."""
    from baselines.multistart import multistart, stored_starts

    runs = {}
    for mode, address in (("serial", None), ("ray", cluster.address)):
        folder = tmp_path / mode
        multistart(None, 2, 1, folder / "jstar", starts_folder=folder / "starts", address=address)
        runs[mode] = {
            name: np.concatenate([p.z.ravel() for p in sol.phases])
            for name, sol in stored_starts(folder / "starts").items()
        }
    assert runs["serial"].keys() == runs["ray"].keys() and len(runs["serial"]) == 2
    for name, z in runs["serial"].items():
        assert np.array_equal(z, runs["ray"][name]), name
