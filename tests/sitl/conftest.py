"""Fixtures for the sitl_mock tests: free loopback port ranges and fleets that always stop."""

from __future__ import annotations

import gc

import pytest
from ports import free_block
from sitl_gcs import PX4_BANK

from sitl_mock.launcher import MockFleet, VehicleSpec, default_home


@pytest.fixture
def base_port():
    """A free base port for ``n`` vehicles in the mock's PX4 layout (tests/ports.py)."""
    return lambda n=1: free_block(2, PX4_BANK)


@pytest.fixture
def fleet_factory():
    """Mock fleets started on free ports, stopped at the end. While one flies, the suite's
    long-lived objects are frozen out of the collector's way (as ``Flight`` does in flight):
    the test's setpoint stream runs on a thread of the pytest process, and late in the suite a
    full collection of that heap can hold it past PX4's offboard-loss timeout (1.3 s simulated
    = 0.33 s of wall time at x4); once, 27 min into a quiet run, the mock failsafed so."""
    fleets: list[MockFleet] = []
    gc.freeze()

    def make(n: int = 1, autopilot: str = "px4", speedup: float = 4.0,
             ready_delay: float = 1.0, extra_args=(), faults=None, **kw) -> MockFleet:
        base = free_block(2, PX4_BANK)
        specs = [VehicleSpec(i, i + 1, default_home(i), autopilot=autopilot, faults=faults)
                 for i in range(n)]
        fleet = MockFleet(specs, speedup=speedup, ready_delay=ready_delay, base_port=base,
                          extra_args=extra_args, **kw)
        fleets.append(fleet)
        return fleet.start()

    try:
        yield make
    finally:
        for f in fleets:
            f.stop()
        gc.unfreeze()
