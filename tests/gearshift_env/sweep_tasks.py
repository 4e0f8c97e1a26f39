"""Tasks that the Ray workers of ``test_sweep.py`` import: a real NLP solve through the
project's multi-phase transcription and store (the double integrator of ``test_multiphase``),
small enough for the default CI. Each solve leaves a ``started-*`` marker, so a test can count
solves and find the worker's process."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from gearshift_env.infra.files import Store
from tests.baselines.test_multiphase import _double_integrator, _guess


def solve(item: tuple[str, float, float]) -> np.ndarray:
    """The optimum (decision vector) of the two-phase minimum-time double integrator to rest
    at x = ``target``, cached in ``folder``; ``hold`` seconds of waiting before the solve."""
    folder, target, hold = item

    def make(tmp: Path) -> None:
        Path(folder, f"started-{target:g}-{os.getpid()}").touch()
        time.sleep(hold)
        nlp = _double_integrator(10, "di_sweep")
        res = nlp.solve(_guess(nlp, 1.5), np.array([target, 1.0]), [0.1, 0.1], [5.0, 5.0])
        assert res.success, res.status
        with open(tmp, "wb") as f:
            np.save(f, res.x)

    Path(folder).mkdir(parents=True, exist_ok=True)
    return Store(folder).get(f"di-{target:g}.npy", make, np.load)


def threads(_: int) -> str | None:
    """The worker's ``OMP_NUM_THREADS``."""
    return os.environ.get("OMP_NUM_THREADS")
