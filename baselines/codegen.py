"""C code generation of an NLP's functions, compiled once and cached by the hash of the source.

``compiled_library(solver, name)`` writes the C of the functions IPOPT calls (objective,
constraints, their derivatives and the Lagrangian Hessian), hashes it together with the compiler
command, and compiles it into ``$GEARSHIFT_CACHE/nlp/<hash>.so`` unless that file is already
there. The same model code gives the same C, so a later process (or a CI run with a warm cache)
loads the library in milliseconds; any change of model, parameters or grid changes the hash.
The library is written under a temporary name and renamed, so an interrupted compile leaves
nothing half-written behind.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

# Measured on the default gearshift NLP (51 MB of C, gcc 12, one core): -O0 compiles in 49 s and
# solves the min-jerk problem in 25 s, -O1 compiles in 226 s and solves it in 14.5 s (the
# Lagrangian Hessian 2.7x faster). A library is compiled once per model change and then cached,
# so the solve time decides.
CFLAGS = ("-O1", "-fPIC", "-shared")


def cache_root() -> Path:
    """The project's cache folder (``GEARSHIFT_CACHE``, default ~/.cache/gearshift)."""
    root = os.environ.get("GEARSHIFT_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "gearshift"
    )
    return Path(root)


def cache_dir() -> Path:
    """Where compiled NLP libraries are kept."""
    return cache_root() / "nlp"


def compiler() -> str | None:
    """The C compiler to use (``CC``, else gcc or cc on the PATH), or None."""
    for cc in (os.environ.get("CC"), "gcc", "cc"):
        if cc and shutil.which(cc):
            return cc
    return None


def compiled_library(solver: ca.Function, name: str) -> str:
    """Path of the compiled library of ``solver``'s NLP functions (compiling it if needed).

    Raises ``RuntimeError`` with the compiler's message if no compiler is found or it fails.
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC): use compiled=False for the VM")
    with tempfile.TemporaryDirectory(prefix="gearshift-cg-") as tmp:
        cwd = os.getcwd()
        try:  # generate_dependencies writes into the working directory
            os.chdir(tmp)
            solver.generate_dependencies(f"{name}.c")
        finally:
            os.chdir(cwd)
        source = Path(tmp) / f"{name}.c"
        digest = hashlib.sha256()
        digest.update(" ".join((cc, *CFLAGS, str(getattr(ca, "__version__", "")))).encode())
        digest.update(source.read_bytes())
        target = cache_dir() / f"{name}-{digest.hexdigest()[:20]}.so"
        if target.exists():
            return str(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_suffix(f".{os.getpid()}.tmp")
        proc = subprocess.run(
            [cc, *CFLAGS, str(source), "-o", str(partial)], capture_output=True, text=True
        )
        if proc.returncode != 0:
            partial.unlink(missing_ok=True)
            raise RuntimeError(f"compiling {source.name} failed:\n{proc.stderr[-2000:]}")
        os.replace(partial, target)
    return str(target)
