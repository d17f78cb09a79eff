"""Fixtures for the sitl_mock tests: free loopback port ranges and fleets that always stop."""

from __future__ import annotations

import itertools
import os
import socket

import pytest

from sitl_mock.launcher import MockFleet, VehicleSpec, default_home

_counter = itertools.count()


def _free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_base_port(count: int = 1) -> int:
    """A base port >= 15000 whose ground-station and vehicle ports for ``count`` vehicles are
    free; spread by pid so parallel pytest processes do not race for the same range."""
    offset = (os.getpid() % 40) * 100
    for _ in range(400):
        base = 15000 + (offset + 100 * next(_counter)) % 40000
        ports = [base + i for i in range(count)] + [base + 40 + i for i in range(count)]
        if all(_free(p) for p in ports):
            return base
    raise RuntimeError("no free port range")


@pytest.fixture
def base_port():
    return free_base_port


@pytest.fixture
def fleet_factory():
    fleets: list[MockFleet] = []

    def make(n: int = 1, autopilot: str = "px4", speedup: float = 4.0,
             ready_delay: float = 1.0, extra_args=(), faults=None, **kw) -> MockFleet:
        base = free_base_port(n)
        specs = [VehicleSpec(i, i + 1, default_home(i), autopilot=autopilot, faults=faults)
                 for i in range(n)]
        fleet = MockFleet(specs, speedup=speedup, ready_delay=ready_delay, base_port=base,
                          extra_args=extra_args, **kw)
        fleets.append(fleet)
        return fleet.start()

    yield make
    for f in fleets:
        f.stop()
