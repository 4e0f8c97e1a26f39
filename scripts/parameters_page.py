"""Write docs/parameters.md: every model parameter with its default, unit and note, read from
``gearshift_env/model/params.py`` (its field comments), under a hand-written note on sources.

``python scripts/parameters_page.py`` rewrites the page; ``--check`` exits 1 if it is stale
(the test suite runs the check, so the page cannot drift from the code).
"""

from __future__ import annotations

import ast
import dataclasses
import sys
from pathlib import Path

from gearshift_env.model.params import Params

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "gearshift_env" / "model" / "params.py"
PAGE = ROOT / "docs" / "parameters.md"

HEADER = """# Parameters

Generated from `gearshift_env/model/params.py` by `python scripts/parameters_page.py` (a test
fails when this page and the code disagree). Every value is a field of a frozen dataclass;
`gym.make("Gearshift-v0", params={"engine.v_im": 0.015})` or `dataclasses.replace` makes a
variant, and `validate` names a bad field.

## Where the numbers come from

The paper [P] gives the model's structure (eqs. 1-30) and relative results (Table 3), but no
parameter values. They come from public material of the same research group:

* **The genset** (engine with turbocharger and wastegate, generator): the mean-value engine
  model "MVEM2" of Sivertsson & Eriksson (2014), the model [P] cites, with the parameters of
  the LiU-D-El package as published with the Yop optimal-control toolbox (V. Leek and
  L. Eriksson, GitHub `ViktorLeek/yop`); the default is its rounded set, whose start state is an
  exact steady state, and `full_precision_engine()` gives the full-precision set.
* **The driveline, vehicle and scenario** (gear ratios, final drive, shaft stiffness and
  damping, inertias, road load, the start speed and the phase durations of a 20 km/h up-shift):
  the truck up-shift example of the same toolbox, whose equations match [P] eqs. 12-22 term for
  term; that these are the paper's own numbers is likely, not proven.
* **The backlash**: ψ1 = 1000 and β = 20° from [P] Fig. 4; the 20-40 crankshaft-degree range of
  Lagerberg's work on driveline backlash.

Assumed where no public source gives a value (changeable like every other field): κ switching at
±β/2; ψ2 = 10; β = 20 crankshaft degrees referred to the wheel side (0.0294 rad); the
lash at +β/2 at the start; the wastegate and generator rate limits (3 1/s, 1e4 N m/s); the
fuel weight δ (swept); the minimum phase durations and the 0.2/0.4 s split of phase 3; a
40 t truck with rolling coefficient 0.03 (they reproduce the example's road load and inertia);
the generator's no-load loss subtracted so that P_gen = 0 means no shaft load. Why each of
these: [The model](model.md).
"""


def _comments() -> dict[tuple[str, str], str]:
    """The trailing comment of each ``name: type = value  # comment`` field line, by class."""
    lines = SOURCE.read_text().splitlines()
    out: dict[tuple[str, str], str] = {}
    for node in ast.parse(SOURCE.read_text()).body:
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                    text = lines[item.lineno - 1]
                    comment = text.split("#", 1)[1].strip() if "#" in text else ""
                    out[(node.name, item.target.id)] = comment
    return out


def page() -> str:
    sys.path.insert(0, str(ROOT))

    comments = _comments()
    parts = [HEADER]
    defaults = Params()
    for group in dataclasses.fields(defaults):
        value = getattr(defaults, group.name)
        cls = type(value)
        doc = (cls.__doc__ or "").strip().splitlines()[0]
        parts.append(f"\n## `{group.name}`: {doc}\n")
        parts.append("| field | default | unit and note |\n|---|---|---|")
        for f in dataclasses.fields(value):
            note = comments.get((cls.__name__, f.name), "").replace("|", "\\|")
            parts.append(f"| `{group.name}.{f.name}` | `{getattr(value, f.name)!r}` | {note} |")
    return "\n".join(parts) + "\n"


if __name__ == "__main__":
    text = page()
    if "--check" in sys.argv[1:]:
        sys.exit(0 if PAGE.exists() and PAGE.read_text() == text else 1)
    from gearshift_env.infra.files import write_text

    write_text(PAGE, text)  # atomic: an interrupted run leaves the old page
    print(f"wrote {PAGE}")
