"""Shared fixtures."""

from __future__ import annotations

import pytest

from gearshift_env.model.params import Params
from gearshift_env.model.scenario import Scenario


@pytest.fixture(scope="session")
def params() -> Params:
    return Params()


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return Scenario()
