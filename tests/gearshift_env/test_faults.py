"""The fault-injection script's faults as tests (``benchmarks/faults.py``): every one must be
survived with no finished data lost. The faults that need the compiled NLP (several minutes
of compiling and solving) are marked slow, and so is the truncated kernel (two builds of the
env's step, 2 min): the altered kernel takes the same path of recovery by default."""

from __future__ import annotations

import importlib.util
import sys

import pytest

from tests.root import ROOT

_PATH = ROOT / "benchmarks" / "faults.py"
_spec = importlib.util.spec_from_file_location("faults", _PATH)
assert _spec is not None and _spec.loader is not None
faults = importlib.util.module_from_spec(_spec)
sys.modules["faults"] = faults
_spec.loader.exec_module(faults)

NEED_NLP = {
    "nlp-truncated",
    "nlp-altered",
    "out-suffix",
    "jstar-corrupt",
    "nlp-compile-killed",
    "solve-killed",
}
SLOW = NEED_NLP | {"kernel-truncated"}


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in faults.FAULTS],
)
def test_fault_is_survived_without_losing_data_or_changing_a_result(name):
    row = faults.run(name)
    print(row)
    assert row.survived and row.data_lost == 0 and row.silent == 0, row.note
