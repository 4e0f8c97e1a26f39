"""The env step as compiled C, generated from the shared model (the fast path).

For each phase one CasADi Function traces ``step.step_outputs`` (what a step that stays inside
that phase computes, from the same model functions) with CasADi symbols. Whether the phase
ends, what the residuals cost and the bookkeeping stay in ``episode``'s rules.

The four Functions are written as C loops over envs in structure-of-arrays layout
(``codegen.soa_loop``; the compiler vectorises them with glibc's vector maths) plus a
dispatcher that groups the envs by phase; the library is compiled once per model and CPU into
``$GEARSHIFT_CACHE/kernels/`` and called through ctypes on pre-bound buffers: one call per env
step (a batch of one), or one per vector-env step.

Layouts (float64): ``step.IN`` and ``step.OUT``, one column per env. No fast-math: a NaN from
leaving the model's domain propagates into ``OUT["finite"]``, which the caller checks; the
vector maths is within a few ulp of the scalar maths of the Python reference.
"""

from __future__ import annotations

import ctypes
import functools
import os
import re
import struct
import subprocess
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .casadi_ops import CASADI
from .infra.codegen import cache_root, compile_cached, compiler, native_cflags, soa_header, soa_loop
from .infra.files import build_folder
from .model.integrate import substeps
from .model.params import Params
from .model.phases import PHASES
from .model.scenario import Form
from .observation import N_OBS
from .step import IN, N_DYNAMIC, N_IN, N_OUT, OBS_ROWS, OUT, WEIGHT_FIELDS, step_outputs

__all__ = [
    "IN",
    "N_DYNAMIC",
    "N_IN",
    "N_OUT",
    "OBS_ROWS",
    "OUT",
    "WEIGHT_FIELDS",
    "StepKernel",
    "observation_rows",
    "phase_function",
    "step_kernel",
]

_DRIVER = """
/* n envs in structure-of-arrays layout (element k of env i at in[k n + i]); env i is in phase
   phase[i], or skipped if phase[i] < 0; idx is scratch for n indices. Returns 1 if a phase is
   out of range (nothing is stepped then), else 0. */
int gearshift_step_batch(long n, const long long* phase, long long* idx,
                         const double* in, double* out) {
  long count[4] = {0, 0, 0, 0}, fill[4], i, k;
  for (i = 0; i < n; ++i) {
    if (phase[i] > 3) return 1;
    if (phase[i] >= 0) count[phase[i]]++;
  }
  fill[0] = 0;
  for (k = 1; k < 4; ++k) fill[k] = fill[k - 1] + count[k - 1];
  for (i = 0; i < n; ++i)
    if (phase[i] >= 0) idx[fill[phase[i]]++] = i;
  for (k = 0; k < 4; ++k) fill[k] -= count[k];
  if (count[0]) phase_0(count[0], idx + fill[0], n, in, out);
  if (count[1]) phase_1(count[1], idx + fill[1], n, in, out);
  if (count[2]) phase_2(count[2], idx + fill[2], n, in, out);
  if (count[3]) phase_3(count[3], idx + fill[3], n, in, out);
  return 0;
}

/* One env (n = 1) in phase `phase`; returns 1 if the phase is out of range. */
int gearshift_step_one(long phase, const double* in, double* out) {
  static const long long zero = 0;
  switch (phase) {
    case 0: phase_0(1, &zero, 1, in, out); return 0;
    case 1: phase_1(1, &zero, 1, in, out); return 0;
    case 2: phase_2(1, &zero, 1, in, out); return 0;
    case 3: phase_3(1, &zero, 1, in, out); return 0;
    default: return 1;
  }
}
"""


def phase_function(
    k: int, params: Params, dt: float, h_max: float, h_lash: float, form: Form
) -> ca.Function:
    """The CasADi Function of one env step inside phase ``k`` (row ``IN`` -> row ``OUT``):
    ``step.step_outputs`` traced with CasADi symbols."""
    row = ca.SX.sym("in", N_IN)
    out = ca.vertcat(*step_outputs(k, row, params, dt, h_max, h_lash, form, CASADI))
    assert out.shape[0] == N_OUT
    return ca.Function(f"phase_{k}", [row], [out], {"cse": True})


class StepKernel:
    """The compiled env step of one model, step length and substep rule (shared per process);
    ``vectorise=False`` builds the same C with its loops left scalar."""

    def __init__(
        self,
        params: Params,
        dt: float,
        h_max: float,
        h_lash: float,
        form: Form,
        vectorise: bool = True,
    ):
        self.substeps = tuple(substeps(spec, dt, h_max, h_lash) for spec in PHASES)
        fns = [phase_function(k, params, dt, h_max, h_lash, form) for k in range(len(PHASES))]
        loops = (soa_loop(f, f.name(), rows_from=OBS_ROWS) for f in fns)
        code = soa_header() + "".join(loops) + _DRIVER
        with build_folder(cache_root() / "kernels") as tmp:
            source = tmp / "gearshift_step.c"
            source.write_text(code)
            flags = native_cflags(vectorise)
            name = "gearshift_step" if vectorise else "gearshift_step_scalar"
            self.path = compile_cached(source, name, flags, "kernels")
        self.vectorise = vectorise
        self._lib = ctypes.CDLL(self.path)
        self._batch = self._lib.gearshift_step_batch
        self._batch.restype = ctypes.c_int
        self._batch.argtypes = [ctypes.c_long] + [ctypes.c_void_p] * 4
        self._one = self._lib.gearshift_step_one
        self._one.restype = ctypes.c_int
        self._one.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p]

    def bind(self, row_in: np.ndarray, row_out: np.ndarray) -> Any:
        """A call ``f(phase)`` stepping ``row_in`` into ``row_out`` (the caller owns both)."""
        _check_row(row_in, N_IN)
        _check_row(row_out, N_OUT)
        one, pin, pout = self._one, row_in.ctypes.data, row_out.ctypes.data

        def call(k: int) -> None:
            if one(k, pin, pout):
                raise ValueError(f"invalid phase {k}")

        call.buffers = (row_in, row_out)  # type: ignore[attr-defined]  # keep them alive
        return call

    @staticmethod
    def loader(row_in: np.ndarray) -> Any:
        """A call ``load(*values)`` writing the ``N_DYNAMIC`` dynamic inputs (``IN``'s first
        rows) into ``row_in``: struct's packing, a quarter of NumPy's per-element conversion."""
        _check_row(row_in, N_IN)
        return functools.partial(struct.Struct(f"{N_DYNAMIC}d").pack_into, row_in.data.cast("B"), 0)

    def step_batch(self, phases: np.ndarray, cols_in: np.ndarray, cols_out: np.ndarray) -> None:
        """Step every env i with ``phases[i] >= 0``: columns of ``IN`` -> columns of ``OUT``.

        ``cols_in`` (N_IN, n) and ``cols_out`` (N_OUT, n): one column per env, C order, except
        the observations (``OUT[OBS_ROWS:]``), stored env by env: ``observation_rows(cols_out)``.
        """
        n = len(phases)
        if (
            phases.dtype != np.int64
            or cols_in.shape != (N_IN, n)
            or cols_out.shape != (N_OUT, n)
            or cols_in.dtype != np.float64
            or cols_out.dtype != np.float64
            or not (cols_in.flags.c_contiguous and cols_out.flags.c_contiguous)
        ):
            raise ValueError("step_batch needs int64 phases and C-ordered float64 columns")
        idx = np.empty(n, np.int64)
        if self._batch(
            n, phases.ctypes.data, idx.ctypes.data, cols_in.ctypes.data, cols_out.ctypes.data
        ):
            raise ValueError("step_batch: a phase index is out of range")


def _check_row(buf: np.ndarray, n: int) -> None:
    """A kernel buffer of one env: contiguous float64 of shape (n,), else a ``ValueError``."""
    if buf.dtype != np.float64 or buf.shape != (n,) or not buf.flags.c_contiguous:
        raise ValueError(f"kernel buffers must be contiguous float64 of shape ({n},)")


def observation_rows(cols_out: np.ndarray) -> np.ndarray:
    """The observations in ``step_batch``'s output, a view of shape (n, 2, N_OBS): after the
    step if the phase goes on ([:, 0]) and if the next phase starts ([:, 1])."""
    n = cols_out.shape[1]
    return cols_out[OBS_ROWS:].reshape(n, 2, N_OBS)


_KERNELS: dict[Any, StepKernel | Exception] = {}
# the kernel's build: vectorised loops (default) or scalar ones, GEARSHIFT_KERNEL=scalar
KERNEL_BUILDS = ("vector", "scalar")


def step_kernel(params: Params, dt: float, h_max: float, h_lash: float, form: Form) -> StepKernel:
    """The kernel of a model (built, compiled or loaded once per process), vectorised unless
    ``GEARSHIFT_KERNEL=scalar``. A build that failed (no working compiler, a read-only cache)
    raises its error again without a second try."""
    build = os.environ.get("GEARSHIFT_KERNEL", "vector")
    if build not in KERNEL_BUILDS:
        raise ValueError(f"GEARSHIFT_KERNEL = {build!r}: one of {KERNEL_BUILDS}")
    key = (params, float(dt), float(h_max), float(h_lash), form, build)
    if key not in _KERNELS:
        try:
            _KERNELS[key] = StepKernel(params, dt, h_max, h_lash, form, build == "vector")
        except (RuntimeError, OSError) as exc:
            _KERNELS[key] = exc
    found = _KERNELS[key]
    if isinstance(found, Exception):
        raise found
    return found


_VECTOR_SYMBOL = re.compile(rb"_ZGV([bcde])N(\d+)v_([a-z0-9]+)")
_VECTOR_UNITS = {"b": "SSE4", "c": "AVX", "d": "AVX2", "e": "AVX-512"}  # the x86_64 vector ABI


def vector_maths(path: str | Path) -> dict[str, list[str]]:
    """The vector-maths functions a compiled library calls (glibc's libmvec, named by the
    x86_64 vector ABI, ``_ZGV<unit>N<lanes>v_<function>``): unit and lanes -> functions."""
    found: dict[str, set[str]] = {}
    for unit, lanes, fn in _VECTOR_SYMBOL.findall(Path(path).read_bytes()):
        label = f"{_VECTOR_UNITS[unit.decode()]} x{lanes.decode()}"
        found.setdefault(label, set()).add(fn.decode())
    return {k: sorted(v) for k, v in sorted(found.items())}


def build_target() -> str:
    """The instruction set ``-march=native`` builds the kernel for (the compiler's answer)."""
    cc = compiler()
    if cc is None:
        return "no compiler"
    try:
        out = subprocess.run(
            [cc, "-march=native", "-Q", "--help=target"],
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0] == "-march=":
            return parts[1]
    return "unknown"
