"""C code of CasADi Functions, compiled once and cached by the hash of the source.

``soa_loop(f, name)`` writes the C of an SX Function as a loop over many evaluations in
structure-of-arrays layout, which the C compiler vectorises (``-fopenmp-simd``, the vector
maths of glibc's libmvec): the batched env step. ``compile_cached(source, name, cflags, kind)``
hashes the C together with the compiler command, CasADi's version and (for ``-march=native``)
the CPU, and compiles it into ``$GEARSHIFT_CACHE/<kind>/<name>-<hash>.so`` unless that entry is
already there and intact (``files.Store``: checked against its recorded checksum before it is
loaded; several processes on an empty cache compile it once). The same model code gives the
same C, so a later process (or a CI run with a warm cache) loads the library in milliseconds;
any change of model or parameters changes the hash.
"""

from __future__ import annotations

import hashlib
import math
import os
import platform
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

from .files import Store, run_build


def cache_root() -> Path:
    """The project's cache folder (``GEARSHIFT_CACHE``, default ~/.cache/gearshift)."""
    root = os.environ.get("GEARSHIFT_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "gearshift"
    )
    return Path(root)


def compiler() -> str | None:
    """The C compiler to use (``CC``, else gcc or cc on the PATH), or None."""
    for cc in (os.environ.get("CC"), "gcc", "cc"):
        if cc and shutil.which(cc):
            return cc
    return None


def compile_cached(source: Path, name: str, cflags: Sequence[str], kind: str) -> str:
    """Path of the shared library of the C file ``source``, checked against its recorded
    checksum, compiled first (once, under the entry's lock) if it is missing or unusable.

    The entry is keyed by the C together with the compiler command, CasADi's version and (for
    ``-march=native``) the CPU; the compiler runs in a build that dies with this process
    (``files.run_build``). Raises ``RuntimeError`` with the compiler's message if no compiler
    is found or it fails.
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC)")
    digest = hashlib.sha256()
    digest.update(" ".join((cc, *cflags, str(getattr(ca, "__version__", "")))).encode())
    if "-march=native" in cflags:
        digest.update(_cpu_identity().encode())
    digest.update(source.read_bytes())
    key = digest.hexdigest()
    store = Store(cache_root() / kind)

    def make(tmp: Path) -> None:
        size = source.stat().st_size / 1e6
        print(
            f"gearshift: compiling {source.name} ({size:.1f} MB of C, {cflags[0]}), once per"
            f" model change, into {store.root}: {_build_estimate(size, cflags)}",
            file=sys.stderr,
            flush=True,
        )
        t0 = time.perf_counter()
        proc = run_build([cc, *cflags, str(source), "-o", str(tmp), "-lm"])
        if proc.returncode != 0:
            raise RuntimeError(f"compiling {source.name} failed:\n{proc.stderr[-2000:]}")
        print(f"gearshift: compiled in {time.perf_counter() - t0:.0f} s", file=sys.stderr)

    return str(store.get(f"{name}-{key[:20]}.so", make, lambda path: path, key=key))


# seconds of one core per MB of C, measured with gcc 12 on an AMD EPYC: the whole NLP's 52 MB
# at -O0 49 s and at -O1 4.6 min (5.3 s/MB); the per-interval blocks' files of 0.4 to 1.6 MB at
# -O1 6 to 39 s (up to 32 s/MB: second-order functions, one per substep); -O2 taken as -O1; the
# env kernel's 0.6 MB at -O3, vectorised, 47 s
_SECONDS_PER_MB = {"-O0": 1.0, "-Og": 1.0, "-O3": 80.0}  # -O3: the vectorised env kernel
_SECONDS_PER_MB_OPTIMISED = {"small": 32.0, "large": 5.3}  # under 5 MB, and over it


def _build_estimate(size_mb: float, cflags: Sequence[str]) -> str:
    """Roughly how long a compile of ``size_mb`` MB of C takes (one quiet core)."""
    rate = _SECONDS_PER_MB_OPTIMISED["small" if size_mb < 5 else "large"]
    seconds = size_mb * _SECONDS_PER_MB.get(cflags[0], rate)
    if seconds < 20:
        return "a few seconds"
    if seconds < 90:
        return f"about {10 * round(seconds / 10):.0f} s of one core"
    return f"about {seconds / 60:.0f} min of one core"


def _cpu_identity() -> str:
    """The CPU model and feature flags (a library built for one CPU may not run on another)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    keep = [line for line in lines if line.startswith(("model name", "flags"))]
    return "\n".join(sorted(set(keep)))


def native_cflags(vectorise: bool = True) -> tuple[str, ...]:
    """Flags of the vectorised batch code: the host's vector units, no errno from maths, no
    trapping maths (the results are the same; without it GCC will not compute both arms of a
    branch, and a loop with a branch does not vectorise), and sin/cos kept apart (fused into
    sincos they would have no vector version). ``vectorise=False``: the same build with its
    loops left scalar (the measured fallback of ``gearshift bench``)."""
    flags = ["-O3", "-fno-math-errno", "-fno-trapping-math"]
    flags += ["-fopenmp-simd"] if vectorise else ["-fno-tree-vectorize", "-fno-openmp-simd"]
    flags += ["-fno-builtin-sin", "-fno-builtin-cos"]
    if platform.machine() in ("x86_64", "AMD64"):
        flags += ["-march=native", "-mprefer-vector-width=512"]
    return (*flags, "-fPIC", "-shared")


# glibc's libmvec has vector versions of these (expm1 and tanh since glibc 2.35); declared so,
# a loop that calls them vectorises. tanh is computed from one expm1 (gs_tanh): libmvec's tanh
# costs about twice its expm1 here, and the result is as accurate (a few ulp, every argument).
_SIMD_HEADER = """#include <math.h>
#if defined(__GLIBC__) && defined(__x86_64__)
#define GS_SIMD __attribute__((simd("notinbranch"), const))
double exp(double) GS_SIMD;
double log(double) GS_SIMD;
double pow(double, double) GS_SIMD;
double sin(double) GS_SIMD;
double cos(double) GS_SIMD;
#if __GLIBC_PREREQ(2, 35)
double expm1(double) GS_SIMD;
#endif
#endif
/* tanh x = -e / (2 + e) with e = expm1(-2 |x|), the sign of x */
static inline double gs_tanh(double x) {
  const double e = expm1(-2.0 * fabs(x));
  return copysign(-e / (2.0 + e), x);
}
"""

_BINARY = {
    "ADD": "{0} + {1}",
    "SUB": "{0} - {1}",
    "MUL": "{0} * {1}",
    "DIV": "{0} / {1}",
    "POW": "pow({0}, {1})",
    "LT": "(double) ({0} < {1})",
    "LE": "(double) ({0} <= {1})",
    "EQ": "(double) ({0} == {1})",
    "NE": "(double) ({0} != {1})",
    "AND": "(double) ({0} != 0 && {1} != 0)",
    "OR": "(double) ({0} != 0 || {1} != 0)",
    "FMIN": "({1} < {0} ? {1} : {0})",  # Python's min(a, b)
    "FMAX": "({1} > {0} ? {1} : {0})",  # Python's max(a, b)
    "IF_ELSE_ZERO": "({0} != 0 ? {1} : 0.0)",
    "COPYSIGN": "copysign({0}, {1})",
    "ATAN2": "atan2({0}, {1})",
}
_UNARY = {
    "ASSIGN": "{0}",
    "NEG": "-{0}",
    "TWICE": "2.0 * {0}",
    "SQ": "{0} * {0}",
    "INV": "1.0 / {0}",
    "NOT": "(double) ({0} == 0)",
    **{op: f"{op.lower()}({{0}})" for op in ("EXP", "LOG", "SQRT", "SIN", "COS", "TAN")},
    "TANH": "gs_tanh({0})",
    "FABS": "fabs({0})",
}
_OP_NAMES = {getattr(ca, k): k[3:] for k in dir(ca) if k.startswith("OP_")}
SOA_BLOCK = 32  # columns a vectorised block of soa_loop computes before it stores them


def _literal(v: float) -> str:
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return repr(float(v))


def soa_loop(f: ca.Function, name: str, rows_from: int | None = None) -> str:
    """C of ``f`` (SX, one dense input vector, one dense output vector) over selected columns.

    ``static void name(long m, const long long* idx, long n, const double* in, double* out)``
    evaluates ``f`` for the columns ``idx[0..m)`` of the structure-of-arrays ``in`` (element k
    of column i at ``in[k n + i]``) into ``out`` likewise, one instruction of ``f``'s algorithm
    per C statement; outputs ``k >= rows_from`` are stored column by column instead (element k
    of column i at ``out[r n + i (n_out - r) + k - r]``, r = ``rows_from``: a contiguous row of
    them per column; with n = 1 both layouts are the same). The columns go in blocks of
    ``SOA_BLOCK``: a block's results are written to a local buffer contiguously, then copied
    to their columns, because a vector unit without scatter stores (AVX2) cannot vectorise a
    loop that stores to ``out[k n + idx[j]]``.
    """
    if not f.is_a("SXFunction") or f.n_in() != 1 or f.n_out() != 1:
        raise ValueError(f"{f.name()}: soa_loop needs an SX Function of one input and one output")
    n_out = f.nnz_out(0)
    r = n_out if rows_from is None else rows_from
    if not 0 <= r <= n_out:
        raise ValueError(f"{f.name()}: rows_from = {rows_from} outside 0..{n_out}")
    work = ", ".join(f"w{k}" for k in range(f.sz_w()))
    lines = [
        f"static void {name}(long m, const long long* restrict idx, long n,",
        "                    const double* restrict in, double* restrict out) {",
        f"  double buf[{n_out} * {SOA_BLOCK}];",
        "  long j0, b, k;",
        f"  for (j0 = 0; j0 < m; j0 += {SOA_BLOCK}) {{",
        f"    const long len = m - j0 < {SOA_BLOCK} ? m - j0 : {SOA_BLOCK};",
        "#pragma omp simd",
        "    for (b = 0; b < len; ++b) {",
        "      const long long i = idx[j0 + b];",
        f"      double {work};",
    ]
    logs: dict[int, str] = {}  # work variable -> the variable holding its current log
    for k in range(f.n_instructions()):
        op = _OP_NAMES[f.instruction_id(k)]
        args, res = f.instruction_input(k), f.instruction_output(k)
        if op == "INPUT":
            lines.append(f"      w{res[0]} = in[{args[1]} * n + i];")
        elif op == "OUTPUT":
            lines.append(f"      buf[{res[1]} * {SOA_BLOCK} + b] = w{args[0]};")
        elif op == "CONST":
            lines.append(f"      w{res[0]} = {_literal(f.instruction_constant(k))};")
        elif op == "CONSTPOW":
            if args[0] not in logs:
                logs[args[0]] = f"lg{k}"
                lines.append(f"      const double lg{k} = log(w{args[0]});")
            lines.append(f"      w{res[0]} = exp(w{args[1]} * {logs[args[0]]});")
        elif op in _BINARY:
            lines.append(f"      w{res[0]} = {_BINARY[op].format(f'w{args[0]}', f'w{args[1]}')};")
        elif op in _UNARY:
            lines.append(f"      w{res[0]} = {_UNARY[op].format(f'w{args[0]}')};")
        else:
            raise ValueError(f"{f.name()}: operation {op} has no C form in soa_loop")
        if op != "OUTPUT":
            logs.pop(res[0], None)  # w{res[0]} overwritten: its log is stale
    lines += [
        "    }",
        f"    for (k = 0; k < {r}; ++k)",
        "      for (b = 0; b < len; ++b)",
        f"        out[k * n + idx[j0 + b]] = buf[k * {SOA_BLOCK} + b];",
        *(
            [
                "    for (b = 0; b < len; ++b)",
                f"      for (k = {r}; k < {n_out}; ++k)",
                f"        out[{r} * n + idx[j0 + b] * {n_out - r} + k - {r}]"
                f" = buf[k * {SOA_BLOCK} + b];",
            ]
            if r < n_out
            else []
        ),
        "  }",
        "}",
        "",
    ]
    return "\n".join(lines)


def soa_header() -> str:
    """The includes and vector-maths declarations that ``soa_loop`` code needs."""
    return _SIMD_HEADER
