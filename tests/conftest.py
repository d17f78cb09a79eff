"""Shared fixtures: the wind-turbine mission, and its plan computed once per test session."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/ helpers: signal_guard, ports

from solver_cache import warm_solver_cache  # noqa: E402

from planning.mission import builtin_scenario, load_mission  # noqa: E402

pytest_plugins = ["signal_guard"]


@pytest.fixture(scope="session")
def turbine():
    return load_mission(builtin_scenario("wind_turbine"))


@pytest.fixture(scope="session")
def turbine_plan(turbine):
    from planning.optimizer import plan_mission

    plan = plan_mission(turbine)
    warm_solver_cache(plan.mission)
    return plan
