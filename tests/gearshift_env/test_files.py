"""The store: atomic writes, checked entries, locks, builds that die with their parent, and
keys that follow the code."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from gearshift_env.infra.files import Store, atomic, run_build, sweep, write_json, write_with
from tests.root import ROOT


def test_a_failed_write_keeps_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "sub" / "summary.json"
    write_json(path, {"J": 1.0})
    with pytest.raises(RuntimeError), atomic(path) as tmp:
        assert tmp.parent == path.parent and tmp.name != path.name
        tmp.write_text("{half")
        raise RuntimeError("interrupted")
    assert json.loads(path.read_text()) == {"J": 1.0}
    assert sorted(p.name for p in path.parent.iterdir()) == ["summary.json"]
    write_json(path, {"J": 2.0})
    assert json.loads(path.read_text()) == {"J": 2.0}


@pytest.mark.parametrize("name", ["a.sol", "a", "a.npz", "a.tar.gz"])
def test_a_writer_that_appends_a_suffix_writes_the_named_file(tmp_path, name):
    """NumPy appends ``.npz`` to a path; given the open file it cannot."""
    write_with(tmp_path / name, lambda f: np.savez_compressed(f, x=np.arange(3)))
    assert [p.name for p in tmp_path.iterdir()] == [name]
    with np.load(tmp_path / name) as data:
        assert data["x"].tolist() == [0, 1, 2]


def _put(store: Store, name: str, data: bytes, key: str = "k") -> None:
    with store.lock(name):
        store.put(name, lambda tmp: tmp.write_bytes(data), key=key)


@pytest.mark.parametrize("damage", ["truncated", "altered", "no record", "other key"])
def test_a_damaged_entry_is_named_moved_aside_and_made_again(tmp_path, damage):
    store = Store(tmp_path)
    _put(store, "lib.so", b"0123456789" * 100)
    path = store.path("lib.so")
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:500])
    elif damage == "altered":
        path.write_bytes(path.read_bytes().replace(b"5", b"6", 1))
    elif damage == "no record":
        Path(str(path) + ".sha256.json").unlink()
    made = []

    def make(tmp: Path) -> None:
        made.append(1)
        tmp.write_bytes(b"0123456789" * 100)

    key = "other" if damage == "other key" else "k"
    with pytest.warns(UserWarning, match=str(path)):
        got = store.get("lib.so", make, lambda p: p.read_bytes(), key=key)
    assert got == b"0123456789" * 100 and made == [1]
    assert len(list(tmp_path.glob("lib.so.corrupt-*"))) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # intact now: no warning, nothing made
        assert store.get("lib.so", make, lambda p: p.read_bytes(), key=key) == got
    assert made == [1]


def test_temporaries_of_dead_processes_are_swept_and_live_ones_kept(tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = [tmp_path / f".x.npz.{dead.pid}.ab12cd34.tmp", tmp_path / f".build-{dead.pid}-q1"]
    live = [tmp_path / f".x.npz.{os.getpid()}.ab12cd34.tmp", tmp_path / f".build-{os.getpid()}-q2"]
    for p in stale + live:
        p.mkdir() if ".build-" in p.name else p.write_text("")
    assert sorted(sweep(tmp_path)) == sorted(stale)
    assert all(p.exists() for p in live) and not any(p.exists() for p in stale)


_PARENT = """
import sys
from gearshift_env.infra.files import run_build
run_build(["sh", "-c", "sleep 120 & sleep 120; wait"])
"""


def test_a_build_dies_with_its_parent(tmp_path):
    """``kill -9`` of the process that runs a build: the build's whole group goes too."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen([sys.executable, "-c", _PARENT], env=env)
    for _ in range(100):
        time.sleep(0.1)
        kids = subprocess.run(["pgrep", "-f", "sleep 120"], capture_output=True, text=True)
        if kids.stdout.split():
            break
    assert kids.stdout.split(), "the build did not start"
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    for _ in range(50):
        time.sleep(0.1)
        left = subprocess.run(["pgrep", "-f", "sleep 120"], capture_output=True, text=True)
        if not left.stdout.split():
            break
    assert not left.stdout.split(), "the build outlived its parent"


def test_run_build_reports_the_exit_code_and_output():
    proc = run_build(["sh", "-c", "echo out; echo err >&2; exit 3"])
    assert (proc.returncode, proc.stdout, proc.stderr) == (3, "out\n", "err\n")


def test_the_key_of_an_optimum_covers_the_modules_it_imports():
    """The J* key hashes the import closure of the transcription, found from the code: the
    steady start and target, the model and the heuristic guess are in it (that an edit of
    ``steady.py`` re-keys is the fault ``stale-key`` of ``benchmarks/faults.py``)."""
    from gearshift_env.infra.codekey import import_closure

    closure = set(import_closure("baselines.ocp"))
    assert {"gearshift_env.steady", "gearshift_env.model.engine", "baselines.heuristic"} <= closure
    assert "agents.train" not in closure and "gearshift_cli.main" not in closure
