"""What the solver sees, as a key: the NLP's functions, one problem's numbers and the solver.

* ``nlp_digest(params, grid, form)``: SHA-256 of the serialized CasADi functions the NLP is made
  of (each phase's blocks, the start, final and cost functions; the control bounds and the
  scales), built symbolically (about a second), kept in memory and in the cache folder under
  the code that builds them: an edit of that code costs one rebuild, and re-keys nothing unless
  the functions themselves changed.
* ``problem_digest(params, scenario, options, schedule)``: the NLP's digest and the numbers of
  one problem: its parameter vector (the cost weights, the scenario's numbers, the computed
  steady start), its duration bounds and the objective's scale; the solver (CasADi's release,
  which ships IPOPT and MUMPS, and the options that steer it); ``PROCEDURE``, the version of how
  an optimum is found (the ladder, the closure search), to bump where a change of it should
  re-solve what was solved before. How an optimum was found (its start, rungs, closure node,
  multistart) is its provenance, kept in the solution's ``meta``, not in its key.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from typing import Any

import numpy as np

from gearshift_env.infra.codegen import cache_root
from gearshift_env.infra.codekey import code_digest
from gearshift_env.infra.files import write_text
from gearshift_env.model.params import Params
from gearshift_env.model.scenario import Form, Scenario
from gearshift_env.model.schedule import Schedule

from .blocks import control_bounds, shift_blocks, shift_functions
from .config import U_SCALE, Z_SCALE, Grid, OcpOptions
from .problem import problem_numbers

__all__ = ["PROCEDURE", "nlp_digest", "problem_digest", "solver_version"]

PROCEDURE = 1  # how an optimum is found (ladder, closure search): bump to re-solve
_BUILDERS = "baselines.ocp.blocks"  # the code that builds the NLP's functions (and its imports)
# what steers the solver to its optimum (the rest of OcpOptions poses the problem, or only says
# how it is evaluated: compiled or in CasADi's virtual machine, the same numbers)
_SOLVER_FIELDS = ("tol", "max_iter", "transcription", "hessian", "solver", "ipopt")


def solver_version() -> str:
    """The solver that computes an optimum: CasADi's release, which ships IPOPT and MUMPS."""
    import casadi

    return f"casadi {casadi.__version__}"  # type: ignore[attr-defined]


def _spec(params: Params, grid: Grid, form: Form) -> str:
    return json.dumps(
        {
            "params": dataclasses.asdict(params),
            "grid": dataclasses.asdict(grid),
            "form": dataclasses.asdict(form),
        },
        sort_keys=True,
        default=str,
    )


@functools.cache
def nlp_digest(params: Params, grid: Grid, form: Form, cached: bool = True) -> str:
    """The digest of the NLP's functions for a model, grid and scenario form (see the module
    docstring); ``cached=False`` builds them whatever the cache holds."""
    code = code_digest(_BUILDERS)
    name = hashlib.sha256((code + _spec(params, grid, form)).encode()).hexdigest()[:32]
    path = cache_root() / "digests" / f"nlp-{name}.txt"
    if cached and path.is_file():
        text = path.read_text().strip()
        if len(text) == 64 and all(c in "0123456789abcdef" for c in text):
            return text  # else damaged: built again below
    digest = _build_digest(params, grid, form)
    if cached:
        write_text(path, digest + "\n")
    return digest


def _build_digest(params: Params, grid: Grid, form: Form) -> str:

    h = hashlib.sha256()
    for block in shift_blocks(params, grid, form, False):
        h.update(f"{block.name}|{block.intervals}|{block.substeps}|{block.end_kinds}|".encode())
        h.update(f"{block.continuous_controls}|".encode())
        for fn in (block.step, block.slope, block.node, block.end, block.enter, block.switch):
            h.update(b"-" if fn is None else fn.serialize().encode())
    for name, fn in sorted(shift_functions(params, form).items()):
        h.update(name.encode() + fn.serialize().encode())
    h.update(json.dumps(control_bounds(params), default=str).encode())
    h.update(np.ascontiguousarray(Z_SCALE).tobytes() + np.ascontiguousarray(U_SCALE).tobytes())
    return h.hexdigest()


def problem_digest(
    params: Params, scenario: Scenario, options: OcpOptions, schedule: Schedule | None = None
) -> str:
    """The key of one problem's optimum (see the module docstring), 24 hex digits."""

    p, t_lo, t_hi = problem_numbers(params, scenario, options, schedule)
    spec: dict[str, Any] = {
        "nlp": nlp_digest(params, options.grid, scenario.form),
        "p": [float(v).hex() for v in p],
        "durations": [[float(v).hex() for v in t_lo], [float(v).hex() for v in t_hi]],
        "scale": float(options.scale).hex(),
        "solver": solver_version(),
        "solver_options": {k: getattr(options, k) for k in _SOLVER_FIELDS},
        "procedure": PROCEDURE,
    }
    text = json.dumps(spec, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]
