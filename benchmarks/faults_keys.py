"""The fault of a stale key: which edits of the code re-key the optima (``benchmarks/faults.py``
runs it beside the cache faults). Optima are keyed by what the solver sees, so an edit of the
store or the heuristic keeps every key and an edit of a model equation changes it."""

from __future__ import annotations

import shutil
from pathlib import Path

from fault_kit import ROOT, Row, py

from gearshift_env.infra import codekey


def stale_key(work: Path) -> Row:
    """Edits of the code that leave the NLP (the store's, the heuristic's) and one of a model
    equation (the road load 0.1 % higher), each in a copy of the checkout."""
    tree = work / "tree"
    for pkg in codekey.PACKAGES:
        shutil.copytree(ROOT / pkg, tree / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    probe = (
        "import sys; sys.path.insert(0, {t!r}); from baselines.solves import solution_key; "
        "from baselines.jstar import jstar_options; from gearshift_env.model.params import "
        "Params; from gearshift_env.model.scenario import Scenario; o = jstar_options(); "
        "print(solution_key(Params(), Scenario(), o, o.schedule()))"
    )

    def key() -> str:
        return py(probe.format(t=str(tree)), work / "cache", tree).stdout.strip()

    key0 = key()
    edits = {
        "gearshift_env/infra/files.py": ("_SIDECAR = ", "_EDITED = 1\n_SIDECAR = "),
        "baselines/heuristic.py": (
            "from __future__ import annotations",
            "from __future__ import annotations\n_EDITED = 1",
        ),
    }
    for name, (old, new) in edits.items():
        path = tree / name
        path.write_text(path.read_text().replace(old, new, 1))
    key_code = key()
    road = tree / "gearshift_env" / "model" / "driveline.py"
    text = road.read_text()
    road.write_text(
        text.replace("def road_load(", "def _road_load(", 1)
        + ("\n\ndef road_load(w_w, p, sc, ops):\n    return 1.001 * _road_load(w_w, p, sc, ops)\n")
    )
    key_model = key()
    ok = bool(key0) and key_code == key0 and key_model not in (key0, "")
    return Row(
        "edits of the code and of the model",
        ok,
        0,
        f"the store's and the heuristic's edits keep the key: {key_code == key0}; "
        f"a model equation's changes it: {key_model not in (key0, '')}",
    )
