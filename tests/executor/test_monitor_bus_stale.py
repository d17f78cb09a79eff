"""A bus status gone stale while the flight's own MAVLink link still hears the vehicle is the
bus's hiccup (its publisher starved on a loaded machine), not a lost vehicle: the monitor keeps
the vehicle and its tasks. A regression test: three seconds of stale statuses used to declare
the vehicle lost ("no status on the bus") and hand its tasks to the others."""

from __future__ import annotations

import pytest
from fly_support import fly_watched, mission_on_ports, out_and_back_plan, taskless
from ports import free_block

pytestmark = pytest.mark.slow


class _Stale:
    """A cached status that arrived long ago (what the cache holds when nothing new came)."""

    def __init__(self, cached) -> None:
        self.status = cached.status

    def age(self, now_mono: float | None = None) -> float:
        return 30.0


def test_a_stale_bus_status_with_the_link_alive_loses_nobody(tmp_path) -> None:
    base = free_block(70)
    plan = out_and_back_plan(taskless(mission_on_ports(base)))
    stale_seen: list[float] = []

    def setup(flight, monitor) -> None:
        real_get = monitor.cache.get

        def get(vehicle, mission=None, session=None):
            cached = real_get(vehicle, mission, session)
            t = flight.mission_time()
            if vehicle == "uav2" and cached is not None and 3.0 <= t <= 6.0:
                stale_seen.append(t)
                return _Stale(cached)
            return cached

        monitor.cache.get = get

    result, _flight, log, monitor, states = fly_watched(plan, 5.0, tmp_path, base + 50,
                                                        setup=setup)
    assert stale_seen, "the monitor never read uav2's status in the window"
    assert not monitor.lost, monitor.lost
    assert not log.events_of("vehicle_lost"), [e.text for e in log.events_of("vehicle_lost")]
    assert result.ok, result.problems
    for s in states.values():
        assert s.safe, s.describe()
