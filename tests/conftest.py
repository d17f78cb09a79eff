"""Shared fixtures: the wind-turbine mission, and its plan computed once per test session."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/ helpers: signal_guard, ports

from planning.mission import builtin_scenario, load_mission  # noqa: E402

pytest_plugins = ["signal_guard"]


@pytest.fixture(scope="session")
def turbine():
    return load_mission(builtin_scenario("wind_turbine"))


def warm_solver_cache(mission) -> None:
    """Fill the replanner's on-disk solver cache for ``mission`` once per test session, as
    ``executor plan`` would leave it: a flight's replanner is then ready during its takeoff
    and the mission clock starts at the same time after arming in every flight test (the
    faults of the mocks are placed on that clock)."""
    from planning.replan import Replanner

    Replanner(mission).prepare(mission.vehicle_ids, warm=False)


@pytest.fixture(scope="session")
def turbine_plan(turbine):
    from planning.optimizer import plan_mission

    plan = plan_mission(turbine)
    warm_solver_cache(plan.mission)
    return plan
