"""The fault-injection script's faults as tests (``benchmarks/faults.py``): every one must be
survived with no finished data lost. The faults that need the compiled NLP (several minutes
of compiling and solving) are marked slow, and so are those of a minute or more (a fresh
cache's kernel builds, a trainer in a subprocess)."""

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
# and those of a minute or more each (a kernel build in a fresh cache, a trainer's subprocess):
# the suite's quick faults stay in the default run, every fault runs in CI's slow part
SLOW = NEED_NLP | {
    "kernel-truncated",
    "kernel-altered",
    "trainer-killed",
    "checkpoint-corrupt",
    "no-solve",
    "two-trainers",
    "compile-once",
    "model-other-env",  # SB3 models loaded in subprocesses, 10-20 s each
    "crash-training",
    "counts",
}


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in faults.FAULTS],
)
def test_fault_is_survived_without_losing_data_or_changing_a_result(name):
    row = faults.run(name)
    print(row)
    assert row.survived and row.data_lost == 0 and row.silent == 0, row.note
