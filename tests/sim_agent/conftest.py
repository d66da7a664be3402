"""Shared fixtures of the simulation-agent tests: real MuJoCo models, compiled once per session."""

import pytest

from common.parameters import mid_parameters
from sim_agent import model, surfaces


@pytest.fixture(scope="session")
def sims():
    return {name: model.build(s) for name, s in surfaces.BUILTIN.items()}


@pytest.fixture()
def mid():
    return mid_parameters()
