"""Shared fixtures: the wind-turbine mission, and its plan computed once per test session.

Under pytest-xdist (``-n 2``) the workers share the machine: each mock fleet runs in real
time, so the workers share a budget of simulated vehicles (``SITL_MOCK_FLEET_SLOTS``, default
4: never two three-vehicle flights at once; :mod:`sitl_mock.fleet_lock`) while the other
workers run the tests that fly nothing.
"""

from __future__ import annotations

import os
import re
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


#: what a test module that flies real-time mock fleets says (itself or through the helpers
#: it imports): fly_support, test_monitor, interop, the sitl fixtures, the CLI's dry run
FLIES = re.compile(r"fly_with_mocks|fly_watched|fly_monitored|start_mocks|MockFleet|"
                   r"fleet_factory|from interop|import interop|dry.run|\"demo\"|"
                   r"\"fly\"|sitl_gcs import|Gcs\(")


#: modules of small fleets (one or two vehicles): their own group, beside the flights
SMALL_FLEETS = ("sitl", "integration")


def pytest_collection_modifyitems(config, items) -> None:
    """Under ``--dist loadgroup`` the modules that fly three-vehicle flights go to one worker,
    those of small fleets to another (one vehicle may fly beside a flight), and the modules
    that fly nothing run beside them; the fleet lock keeps the flights apart whatever the
    grouping."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    flies: dict[str, bool] = {}
    for item in items:
        path = str(item.path)
        if path not in flies:
            try:
                flies[path] = bool(FLIES.search(item.path.read_text(errors="replace")))
            except OSError:
                flies[path] = False
        if flies[path]:
            small = item.path.parent.name in SMALL_FLEETS
            item.add_marker(pytest.mark.xdist_group("fleets" if small else "flights"))


@pytest.fixture(scope="session")
def turbine():
    return load_mission(builtin_scenario("wind_turbine"))


@pytest.fixture(scope="session")
def turbine_plan(turbine):
    from planning.optimizer import plan_mission

    plan = plan_mission(turbine)
    warm_solver_cache(plan.mission)
    return plan
