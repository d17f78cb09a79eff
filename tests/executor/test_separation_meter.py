"""The bring-down's separation meter: a vehicle told to land counts where its land detector
put it on the ground, not where its drifting estimate wanders until the disarm confirms it."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from executor.flight.separated import SeparatedLanding
from vehicles.state import LandedState


class _Driver:
    def __init__(self, position, landed, armed=True) -> None:
        self.s = SimpleNamespace(position=np.array(position, float), landed=landed, armed=armed,
                                 link=SimpleNamespace(connected=True, vehicle_lost=False))

    def state(self):
        return self.s


def _flight(drivers, landing):
    events = []
    f = SimpleNamespace(
        mission=SimpleNamespace(safety=SimpleNamespace(separation=1.0)), drivers=drivers,
        clock=SimpleNamespace(speedup=10.0, now=time.monotonic), streamer=None,
        lander=SimpleNamespace(landing=landing),
        _event=lambda kind, text, **fields: events.append((kind, text, fields)))
    return f, events


def _counting(sep: SeparatedLanding) -> list[int]:
    """Count the meter's samples (it samples on its own thread)."""
    count = [0]
    add = sep.meter.add

    def counted(t, positions) -> None:
        add(t, positions)
        count[0] += 1
    sep.meter.add = counted
    return count


def _settle(count: list[int], samples: int = 3) -> None:
    """Until the meter has taken ``samples`` more samples, however slow the machine."""
    target = count[0] + samples
    deadline = time.monotonic() + 30.0
    while count[0] < target:
        assert time.monotonic() < deadline, "the meter took no samples"
        time.sleep(0.002)


def test_a_landed_vehicle_is_measured_where_it_touched_down_until_its_disarm() -> None:
    uav2 = _Driver([0.0, 0.0, 0.0], LandedState.ON_GROUND)  # landed, not yet disarmed
    uav1 = _Driver([1.3, 0.0, 2.0], LandedState.IN_AIR)
    f, events = _flight({"uav1": uav1, "uav2": uav2}, landing={"uav1", "uav2"})
    sep = SeparatedLanding(f)
    sep.start_meter()
    count = _counting(sep)
    try:
        _settle(count)
        uav2.s.position = np.array([0.5, 0.0, 0.0])  # its estimate drifts on the ground
        _settle(count)
        uav1.s.position = np.array([1.3, 0.0, 0.0])  # uav1 comes down 1.3 m from it
        _settle(count)
    finally:
        sep.stop_meter(["uav1", "uav2"])
    ((kind, text, fields),) = events
    assert kind == "landing_separation" and fields["ok"], text
    assert abs(fields["min_m"] - 1.3) < 1e-6, text


def test_a_vehicle_on_the_ground_not_told_to_land_is_measured_as_it_moves() -> None:
    """ON_GROUND and armed, but no LAND from us (a takeoff not yet off the ground): its
    telemetry counts."""
    uav2 = _Driver([0.0, 0.0, 0.0], LandedState.ON_GROUND)
    uav1 = _Driver([1.3, 0.0, 0.0], LandedState.IN_AIR)
    f, events = _flight({"uav1": uav1, "uav2": uav2}, landing=set())
    sep = SeparatedLanding(f)
    sep.start_meter()
    count = _counting(sep)
    try:
        _settle(count)
        uav2.s.position = np.array([0.5, 0.0, 0.0])
        _settle(count)
    finally:
        sep.stop_meter(["uav1", "uav2"])
    ((_kind, text, fields),) = events
    assert not fields["ok"] and abs(fields["min_m"] - 0.8) < 1e-6, text
