"""Shared fixtures: the wind-turbine mission, and its plan computed once per test session."""

from __future__ import annotations

import pytest

from planning.mission import builtin_scenario, load_mission


@pytest.fixture(scope="session")
def turbine():
    return load_mission(builtin_scenario("wind_turbine"))


@pytest.fixture(scope="session")
def turbine_plan(turbine):
    from planning.optimizer import plan_mission

    return plan_mission(turbine)
