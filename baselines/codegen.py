"""The NLP's C, compiled once and cached (``gearshift_env.infra.codegen`` does the caching).

``compiled_library(solver, name)`` writes the C of the functions IPOPT calls (objective,
constraints, their derivatives and the Lagrangian Hessian) and returns the cached library in
``$GEARSHIFT_CACHE/nlp/``, compiling it first if that C has not been compiled before.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

import casadi as ca

from gearshift_env.infra.codegen import cache_root, compile_cached, compiler
from gearshift_env.infra.files import build_folder

# Measured on the default gearshift NLP (51 MB of C, gcc 12, one core): -O0 compiles in 49 s and
# solves the min-jerk problem in 25 s, -O1 compiles in 226 s and solves it in 14.5 s (the
# Lagrangian Hessian 2.7x faster). A library is compiled once per model change and then cached,
# so the solve time decides. -fopenmp: the mapped shooting intervals run on all cores (default
# min-jerk solve 38 s -> 30 s on 2 cores, the function evaluations 18.5 s -> 10.9 s).
# With the backlash traverse at 0.25 ms substeps unrolled (16 per interval, 97 MB of C) -O1
# took 18.5 min of one core and min-jerk 0.31 s per iteration; with every interval a chain of
# calls of one substep (``baselines.ocp._interval``, 52 MB) -O1 takes 4.6 min and 0.21 s per
# iteration (serial; -O2: 4.4 min, no faster). ``GEARSHIFT_NLP_OPT=-O0`` (the test suite sets
# it) trades solve speed for a shorter compile, in a library of its own.
CFLAGS = ("-O1", "-fopenmp", "-fPIC", "-shared")

__all__ = [
    "CFLAGS",
    "cache_dir",
    "cache_root",
    "cflags",
    "compile_cached",
    "compiled_library",
    "pin_openmp_runtime",
]

_OPENMP_RUNTIMES = ("libgomp.so.1", "libomp.so", "libomp.so.5")  # GCC's, LLVM's
_pinned: list[ctypes.CDLL] = []


def pin_openmp_runtime() -> None:
    """Load the OpenMP runtime for the life of the process. CasADi unloads a library when its
    last Function goes; if that took the runtime with it, the runtime's idle worker threads
    would crash the process (measured: a segmentation fault in 9 of 12 runs of load, call,
    delete, without the pin; none in 12 with it)."""
    if _pinned:
        return
    for name in _OPENMP_RUNTIMES:
        try:
            _pinned.append(ctypes.CDLL(name))
            return
        except OSError:
            continue


def cflags() -> tuple[str, ...]:
    """``CFLAGS`` with the optimisation level of ``GEARSHIFT_NLP_OPT`` if that is set."""
    level = os.environ.get("GEARSHIFT_NLP_OPT")
    if level is None:
        return CFLAGS
    if level not in ("-O0", "-O1", "-O2", "-O3", "-Og", "-Os"):
        raise ValueError(f"GEARSHIFT_NLP_OPT = {level!r}: one of -O0, -O1, -O2, -O3, -Og, -Os")
    return (level, *CFLAGS[1:])


def cache_dir() -> Path:
    """Where compiled NLP libraries are kept."""
    return cache_root() / "nlp"


def compiled_library(solver: ca.Function, name: str) -> str:
    """Path of the compiled library of ``solver``'s NLP functions (compiling it if needed).

    Raises ``RuntimeError`` with the compiler's message if no compiler is found or it fails.
    """
    if compiler() is None:
        raise RuntimeError("no C compiler found (set CC): use compiled=False for the VM")
    with build_folder(cache_dir()) as tmp:
        cwd = os.getcwd()
        try:  # generate_dependencies writes into the working directory
            os.chdir(tmp)
            solver.generate_dependencies(f"{name}.c")
        finally:
            os.chdir(cwd)
        library = compile_cached(tmp / f"{name}.c", name, cflags(), "nlp")
    pin_openmp_runtime()
    return library
