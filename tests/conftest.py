"""Shared fixtures: the wind-turbine mission, and its plan computed once per test session.

The suite runs on two pytest-xdist workers (``addopts`` in pyproject.toml). Each mock fleet
runs at its speed-up in lockstep with its ground station, and the workers share a budget of
simulated vehicles (``SITL_MOCK_FLEET_SLOTS``, default 6: a three-vehicle flight on each
worker at most; :mod:`sitl_mock.fleet_lock`).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/ helpers: signal_guard, ports

from solver_cache import warm_solver_cache  # noqa: E402

from planning.mission import builtin_scenario, load_mission  # noqa: E402

pytest_plugins = ["signal_guard"]

# The suite starts some hundred Python processes (mock vehicles, ``executor`` commands): with
# PYTHONDONTWRITEBYTECODE set each would compile its sources again (0.4 s of CPU for an
# ``executor`` command). They keep their bytecode outside the source tree instead.
if os.environ.get("PYTHONDONTWRITEBYTECODE") and not os.environ.get("PYTHONPYCACHEPREFIX"):
    del os.environ["PYTHONDONTWRITEBYTECODE"]
    os.environ["PYTHONPYCACHEPREFIX"] = os.path.join(tempfile.gettempdir(),
                                                     f"stlfleet-pycache-{os.getuid()}")


def pytest_configure(config) -> None:
    """The xdist workers fly their mock fleets under the run's shared fleet lock: its slots
    live in a directory the controller makes (its workers inherit the variable) and removes
    at the end."""
    from sitl_mock.fleet_lock import ENV_LOCK

    workerinput = getattr(config, "workerinput", None)
    if workerinput is None:
        if config.getoption("numprocesses", None) and not os.environ.get(ENV_LOCK):
            config._stlfleet_fleet_dir = tempfile.mkdtemp(prefix="stlfleet-fleets-")
            os.environ[ENV_LOCK] = os.path.join(config._stlfleet_fleet_dir, "slot")
    elif not os.environ.get(ENV_LOCK):  # a worker started without the controller's variable
        os.environ[ENV_LOCK] = os.path.join(
            tempfile.gettempdir(), f"stlfleet-fleets-{workerinput['testrunuid']}")


def pytest_unconfigure(config) -> None:
    directory = getattr(config, "_stlfleet_fleet_dir", None)
    if directory is not None:
        import shutil

        from sitl_mock.fleet_lock import ENV_LOCK

        os.environ.pop(ENV_LOCK, None)
        shutil.rmtree(directory, ignore_errors=True)


@pytest.fixture(scope="session")
def turbine():
    return load_mission(builtin_scenario("wind_turbine"))


@pytest.fixture(scope="session")
def turbine_plan(turbine):
    from planning.optimizer import plan_mission

    plan = plan_mission(turbine)
    warm_solver_cache(plan.mission)
    return plan
