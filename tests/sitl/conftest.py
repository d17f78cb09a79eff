"""Fixtures for the sitl_mock tests: free loopback port ranges and fleets that always stop."""

from __future__ import annotations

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
    fleets: list[MockFleet] = []

    def make(n: int = 1, autopilot: str = "px4", speedup: float = 4.0,
             ready_delay: float = 1.0, extra_args=(), faults=None, **kw) -> MockFleet:
        base = free_block(2, PX4_BANK)
        specs = [VehicleSpec(i, i + 1, default_home(i), autopilot=autopilot, faults=faults)
                 for i in range(n)]
        fleet = MockFleet(specs, speedup=speedup, ready_delay=ready_delay, base_port=base,
                          extra_args=extra_args, **kw)
        fleets.append(fleet)
        return fleet.start()

    yield make
    for f in fleets:
        f.stop()
