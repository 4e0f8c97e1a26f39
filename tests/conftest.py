"""Shared fixtures."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from gearshift_env.model.params import Params
from gearshift_env.model.scenario import Scenario
from tests.root import ROOT


@pytest.fixture(scope="session")
def params() -> Params:
    return Params()


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return Scenario()


@pytest.fixture(scope="session")
def jstar_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A J* cache holding copies of the shipped optima (``results/jstar``): tests that score
    against the default J* load it instead of solving it (an optimum of a changed model or OCP
    source has another file name, so it is solved into this folder, never into the repo)."""
    folder = tmp_path_factory.mktemp("jstar")
    for f in (ROOT / "results" / "jstar").glob("*.npz*"):
        shutil.copy(f, folder / f.name)  # each optimum with its checksum record
    return folder
