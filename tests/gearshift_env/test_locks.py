"""Locks name their holder to a waiter and end a wait at the timeout asked for; a writer of
another PID namespace is never judged dead by a PID that means nothing here."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from gearshift_env.infra import locks, processes
from gearshift_env.infra.files import sweep
from gearshift_env.infra.locks import EntryLock, LockTimeout

HOLD = """
import sys, time
from gearshift_env.infra.locks import EntryLock
lock = EntryLock(sys.argv[1])
lock.acquire()
print("held", flush=True)
time.sleep(60)
"""


@pytest.fixture
def held(tmp_path):
    path = tmp_path / "entry.lock"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE)
    assert holder.stdout is not None and holder.stdout.readline().strip() == b"held"
    yield path, holder
    holder.kill()
    holder.wait()


def test_a_wait_names_the_holder_and_ends_at_the_timeout(held, monkeypatch, capsys):
    path, holder = held
    monkeypatch.setattr(locks, "REPORT_AFTER_S", 0.3)
    with pytest.raises(LockTimeout, match=f"pid {holder.pid} on .*since"):
        EntryLock(path).acquire(timeout=1.0)
    assert f"waiting for {path}, held by pid {holder.pid}" in capsys.readouterr().err


def test_the_timeout_comes_from_the_environment(held, monkeypatch):
    path, _ = held
    monkeypatch.setenv("GEARSHIFT_LOCK_TIMEOUT", "0.5")
    with pytest.raises(LockTimeout, match="GEARSHIFT_LOCK_TIMEOUT"):
        EntryLock(path).acquire()
    for bad in ("soon", "nan", "-5", "inf"):  # none of them waits for ever any more
        monkeypatch.setenv("GEARSHIFT_LOCK_TIMEOUT", bad)
        with pytest.raises(ValueError, match="GEARSHIFT_LOCK_TIMEOUT"):
            EntryLock(path).acquire()


def test_a_lock_of_a_dead_holder_is_free_and_reentrant(held):
    path, holder = held
    holder.kill()
    holder.wait()
    lock = EntryLock(path)
    with lock, lock:  # re-entered by its holder
        assert lock.is_locked
    assert not lock.is_locked


def test_a_temporary_of_another_pid_namespace_is_kept_until_it_is_stale(tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    ours = tmp_path / f".x.npz.{processes.owner().rpartition('-')[0]}-{dead.pid}.ab12cd34.tmp"
    foreign = tmp_path / f".y.npz.0badcafe-{dead.pid}.ab12cd34.tmp"  # its PID is not ours
    foreign_build = tmp_path / f".build-0badcafe-{dead.pid}-q1"
    for p in (ours, foreign):
        p.write_text("")
    foreign_build.mkdir()
    assert sweep(tmp_path) == [ours]  # a writer of this namespace, dead: swept
    old = time.time() - processes.FOREIGN_STALE_S - 60
    for p in (foreign, foreign_build):
        os.utime(p, (old, old))
    assert sorted(sweep(tmp_path)) == sorted([foreign, foreign_build])
