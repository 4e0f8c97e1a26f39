"""The independent tasks of a sweep (multistart starts, solves, seeds) on Ray.

``run(fn, items)`` calls ``fn(item)`` for every item as Ray tasks and yields each outcome as it
finishes: on an embedded Ray with this machine's cores by default (started and stopped by the
call, nothing to start by hand), or on the cluster at ``address`` (``"auto"``: the one this
machine belongs to; ``"HOST:PORT"``: its head). Every task gets one CPU and one thread for the
maths (``OMP_NUM_THREADS=1``), so workers do not oversubscribe the cores.

Faults: a task whose worker or node dies is submitted again, at most ``retries`` times, then
counted as failed; an exception inside ``fn`` is a failure at once (retrying a bug repeats it).
Ctrl-C cancels what is still running and stops the sweep. Tasks are meant to be idempotent: the
sweeps of this project write every result through ``files.Store``, so a retried or rerun task
reuses what has finished and an interrupted one leaves no partial file. On a cluster of several
machines the cache folders must be on a file system every node sees.

Why Ray and not a process pool: the same call runs on a laptop and on a cluster, and a worker
that dies is a retried task instead of a broken pool.
"""

from __future__ import annotations

import importlib.util
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")

RETRIES = 2  # resubmissions of a task whose worker died
# what the workers take from the driver: the caches, how the NLP is compiled, where code is
_PASSED_ON = ("GEARSHIFT_CACHE", "GEARSHIFT_NLP_OPT", "XDG_CACHE_HOME", "CC", "PYTHONPATH")


@dataclass
class Tally:
    """Where a sweep stands: tasks finished, failed and resubmitted, out of ``total``."""

    total: int
    done: int = 0
    failed: int = 0
    retried: int = 0


@dataclass(frozen=True)
class Outcome(Generic[T, R]):
    """One task's end: its item and result, or the error it failed with."""

    item: T
    result: R | None
    error: BaseException | None = None


def available() -> bool:
    """Whether Ray is installed (the ``ray`` extra)."""
    return importlib.util.find_spec("ray") is not None


def _check_address(address: str) -> None:
    """Fail within seconds, naming the address, if no Ray head listens at ``HOST:PORT`` (Ray
    itself waits for a missing head for a minute)."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"invalid Ray address {address!r}: 'auto' or HOST:PORT")
    try:
        with socket.create_connection((host, int(port)), timeout=3.0):
            pass
    except OSError as exc:
        raise ConnectionError(f"no Ray cluster at {address} ({exc})") from exc


def connect(address: str | None = None, cpus: int | None = None) -> bool:
    """Join the cluster at ``address``, or start an embedded Ray with ``cpus`` CPUs (default:
    this machine's). Returns whether this call started Ray (then the caller shuts it down).
    ``ImportError`` naming the extra if Ray is not installed."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError('sweeps run on Ray: pip install -e ".[ray]"') from exc
    if ray.is_initialized():
        return False
    env = {"OMP_NUM_THREADS": "1"}
    env.update({k: os.environ[k] for k in _PASSED_ON if k in os.environ})
    kwargs: dict[str, Any] = {
        "runtime_env": {"env_vars": env},
        "log_to_driver": False,
        "configure_logging": False,
    }
    if address is None:  # a Ray of its own, even where a cluster runs on this machine
        kwargs.update(num_cpus=cpus or os.cpu_count() or 1, include_dashboard=False)
    elif address != "auto":
        _check_address(address)
    ray.init(address=address or "local", **kwargs)
    return True


def run(
    fn: Callable[[T], R],
    items: Sequence[T],
    address: str | None = None,
    cpus: int | None = None,
    retries: int = RETRIES,
    tally: Tally | None = None,
) -> Iterator[Outcome[T, R]]:
    """``fn(item)`` for every item as Ray tasks (one CPU each), yielding each ``Outcome`` as it
    finishes; ``tally`` is kept up to date. ``fn`` must be importable by the workers (a
    module-level function of an installed package)."""
    import ray
    from ray.exceptions import RayTaskError, TaskCancelledError

    tally = tally if tally is not None else Tally(len(items))
    if not items:
        return
    started = connect(address, cpus)
    remote = ray.remote(num_cpus=1, max_retries=0)(fn)
    pending: dict[Any, tuple[T, int]] = {remote.remote(item): (item, 0) for item in items}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            ref = ready[0]
            item, attempt = pending.pop(ref)
            try:
                result = ray.get(ref)
            except RayTaskError as exc:  # fn raised: a failure, not retried
                tally.failed += 1
                yield Outcome(item, None, exc.as_instanceof_cause())
                continue
            except (ray.exceptions.RayError, TaskCancelledError) as exc:  # the worker died
                if attempt < retries:
                    tally.retried += 1
                    pending[remote.remote(item)] = (item, attempt + 1)
                else:
                    tally.failed += 1
                    yield Outcome(item, None, exc)
                continue
            tally.done += 1
            yield Outcome(item, result)
    finally:
        for ref in pending:  # Ctrl-C, or the caller stopped: what still runs is cancelled
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


__all__ = ["RETRIES", "Outcome", "Tally", "available", "connect", "run"]
