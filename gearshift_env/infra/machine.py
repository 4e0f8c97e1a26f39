"""The machine a measurement was taken on: the CPU's name, the versions that matter."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import gearshift_env


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def versions() -> dict[str, str]:
    """Versions and the machine, for the record."""
    import casadi
    import gymnasium
    import numpy

    out = {
        "gearshift": gearshift_env.__version__,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "gymnasium": gymnasium.__version__,
        "casadi": str(getattr(casadi, "__version__", "")),
        "machine": platform.machine(),
        "cpu": cpu_model(),
        "cores": str(os.cpu_count()),
    }
    for name in ("stable_baselines3", "torch"):
        try:
            out[name] = __import__(name).__version__
        except ImportError:
            out[name] = "not installed"
    return out
