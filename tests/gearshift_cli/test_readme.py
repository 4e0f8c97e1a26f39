"""The README is a user's manual whose numbers are the shipped results'; the docs follow the code.

Its headline tables must be what the shipped files give: the agents' approaches as
``agents.report.approaches`` prints them from ``results/evaluate`` (every policy, as
``agents.report.overview`` prints it, on docs/agents.md), Table 3 from
``results/reproduce/table3.csv``, the main job's line from ``results/simulate/summary.json``.
"""

from __future__ import annotations

import csv
import json
import re

from tests.root import ROOT

README = (ROOT / "README.md").read_text()


def test_the_readme_is_a_manual_of_at_most_250_lines_with_every_figure_filled_in():
    assert len(README.splitlines()) <= 250
    assert not re.findall(r"[A-Z]{3,}_", README), "an unmeasured placeholder"


def test_every_file_the_readme_links_exists():
    targets = re.findall(r"\]\(([^)#\s]+)\)", README)
    missing = [t for t in targets if "://" not in t and not (ROOT / t).exists()]
    assert targets and not missing, missing


def test_the_agents_table_is_one_row_per_approach_from_the_shipped_evaluations():
    from agents.report import approaches

    rows = [line for line in approaches(ROOT / "results" / "evaluate").splitlines() if line]
    assert 5 <= len(rows) - 2 <= 8, "the README's agent table: at most 8 approaches"
    missing = [line for line in rows if line not in README.splitlines()]
    assert not missing, f"README rows that differ from results/evaluate: {missing}"


def test_the_agents_page_holds_every_shipped_evaluation():
    from agents.report import overview

    page = (ROOT / "docs" / "agents.md").read_text().splitlines()
    rows = [line for line in overview(ROOT / "results" / "evaluate").splitlines() if line]
    assert len(rows) > 6
    missing = [line for line in rows if line not in page]
    assert not missing, f"docs/agents.md rows that differ from results/evaluate: {missing}"


def test_table_3_is_the_shipped_reproduction():
    with (ROOT / "results" / "reproduce" / "table3.csv").open() as f:
        for r in csv.DictReader(f):
            columns = ("d_fuel_pct", "d_jerk_pct", "matched_d_fuel_pct", "matched_d_jerk_pct")
            values = [float(r[k]) for k in columns]
            paper = [float(r[k]) for k in ("paper_d_fuel_pct", "paper_d_jerk_pct")]
            cells = " | ".join(f"{v:+.2f}" for v in [*values, *paper])
            assert f"| {r['phase']} | {cells} |" in README, r["phase"]


def test_the_main_job_prints_what_the_shipped_summary_holds():
    s = json.loads((ROOT / "results" / "simulate" / "summary.json").read_text())
    line = (
        f"  duration {s['duration']:.3f} s, jerk {s['jerk']:.4g}, "
        f"fuel {s['fuel'] * 1e3:.3f} g, J {s['J']:.4g}"
    )
    assert line in README.splitlines()


def test_the_parameters_page_is_generated_from_the_code():
    import subprocess
    import sys

    script = ROOT / "scripts" / "parameters_page.py"
    check = subprocess.run([sys.executable, str(script), "--check"], check=False)
    assert check.returncode == 0, "docs/parameters.md is stale: python scripts/parameters_page.py"


def test_the_readme_evaluate_command_gives_the_readme_number(tmp_path, capsys):
    """The README's evaluation, ``gearshift evaluate results/heuristic/heuristic-tuned.json
    --scenarios default``, scores against the shipped J* by default (no solve, no flag needed)
    and prints the J/J* of the README's table."""
    from gearshift_cli.main import main

    command = ".venv/bin/gearshift evaluate results/heuristic/heuristic-tuned.json"
    assert f"`{command} --scenarios default`" in README
    row = next(line for line in README.splitlines() if line.startswith("| heuristic, CMA-ES"))
    multiple = row.split("|")[3].strip()  # "default: J/J*"
    _, sub, policy = command.split()
    args = [sub, str(ROOT / policy), "--scenarios", "default"]
    assert main([*args, "--no-plots", "--out", str(tmp_path)]) == 0
    assert f"(J/J* {multiple})" in capsys.readouterr().out


def test_the_quick_start_prints_what_its_comment_says(capsys):
    block = README.split("## Quick start", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    expected = block.strip().splitlines()[-1].split("#", 1)[1].strip()
    exec(compile(block, "README quick start", "exec"), {})
    assert capsys.readouterr().out.strip() == expected
