"""The mission clock paced by the vehicles' own clocks (executor.flight.pace): a simulator
slower than wall time (PX4 SIH SITL: 0.83–0.99 x) is flown the plan at the plan's pace."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from fly_support import fly_watched, mission_on_ports, out_and_back_plan, taskless
from ports import free_block

from executor.flight.clock import Clock
from executor.flight.pace import EXTRAPOLATE_S, LEAD_S, STALE_S, VehicleClockPace

BUS_OFFSET = 50


def _feed(pace: VehicleClockPace, vid: str, rate: float, t0: float, t1: float,
          every: float = 0.02, jitter: float = 0.0, seed: int = 1) -> float:
    """Reports of a vehicle whose clock runs at ``rate`` x wall, boot 100 s at wall t0, every
    ``every`` s until t1, arriving up to ``jitter`` s late; returns the last arrival."""
    rng = np.random.default_rng(seed)
    w = t0
    while w <= t1:
        pace.sample(vid, 100.0 + rate * (w - t0), wall=w + rng.uniform(0.0, jitter))
        w += every
    return w - every


def test_no_vehicle_heard_bounds_nothing() -> None:
    assert VehicleClockPace().bound(123.0) == float("inf")


def test_a_vehicle_at_wall_speed_with_jitter_below_the_lead_never_holds_the_clock() -> None:
    p = VehicleClockPace()
    p.publish(10.0, at=10.0)
    for k in range(500):
        w = 10.0 + 0.02 * k
        p.sample("uav1", 5.0 + 0.02 * k, wall=w + (0.09 if k % 7 == 0 else 0.0))
        assert p.bound(w + 0.091) >= w + 0.091  # the station at wall speed is never held


def test_the_bound_follows_a_vehicle_slower_than_wall_time() -> None:
    p = VehicleClockPace()
    p.publish(50.0, at=50.0)
    last = _feed(p, "uav1", 0.8, 50.0, 60.0)
    # 10 s of wall: the vehicle is 8 s on; the station may be L ahead of it (+ the
    # extrapolation since the last report), not 10 s
    b = p.bound(last)
    assert b == pytest.approx(50.0 + 0.8 * (last - 50.0) + LEAD_S, abs=1e-6)
    assert p.bound(last + 0.1) == pytest.approx(b + 0.1, abs=1e-9)
    assert p.bound(last + 0.3) == pytest.approx(b + EXTRAPOLATE_S, abs=1e-9)


def test_the_slowest_vehicle_bounds_and_a_silent_one_holds_nobody() -> None:
    p = VehicleClockPace()
    p.publish(0.0, at=0.0)
    _feed(p, "fast", 1.0, 0.0, 5.0)
    last = _feed(p, "slow", 0.5, 0.0, 5.0)
    assert p.bound(last) == pytest.approx(0.5 * last + LEAD_S, abs=1e-6)
    # "slow" goes silent; "fast" goes on: after STALE_S only "fast" bounds
    last_fast = _feed(p, "fast", 1.0, 0.0, 5.0 + STALE_S + 0.1)
    assert p.bound(last_fast) == pytest.approx(last_fast + LEAD_S, abs=1e-6)
    p.forget("fast")
    assert p.bound(last_fast) == float("inf")


def test_a_vehicle_heard_again_or_rebooted_is_anchored_at_the_station_afresh() -> None:
    p = VehicleClockPace()
    p.publish(0.0, at=0.0)
    _feed(p, "uav1", 0.5, 0.0, 2.0)  # 1 s behind at wall 2 s
    assert p.anchors == 1
    p.publish(3.0, at=3.0)  # the station went on while uav1 was silent
    p.sample("uav1", 101.5, wall=3.0)  # heard again after 1 s: from here on only
    assert p.anchors == 2
    assert p.bound(3.0) == pytest.approx(3.0 + LEAD_S)
    p.sample("uav1", 0.5, wall=3.02)  # its clock went back: rebooted
    assert p.anchors == 3
    assert p.bound(3.02) == pytest.approx(3.0 + LEAD_S, abs=0.021)


def test_a_paced_clock_never_runs_ahead_of_a_slow_vehicle_by_more_than_the_lead() -> None:
    """A real clock against a vehicle at half wall speed reported at 100 Hz from a thread:
    whenever the vehicle's last report is fresh, the clock is at most L (+ the extrapolation
    since that report) ahead of the vehicle's own time since the clock met it."""
    pace = VehicleClockPace()
    clock = Clock(1.0, pace=pace)
    stop = threading.Event()
    reports: list[tuple[float, float]] = []  # (wall, vehicle s since the first report)

    def vehicle() -> None:
        w0 = time.monotonic()
        while not stop.is_set():
            w = time.monotonic()
            reports.append((w, 0.5 * (w - w0)))
            pace.sample("uav1", 7.0 + 0.5 * (w - w0), wall=w)
            time.sleep(0.01)

    th = threading.Thread(target=vehicle, daemon=True)
    c_first = clock.now()
    th.start()
    try:
        while "uav1" not in pace._vehicles:
            time.sleep(0.001)
        # the clock time at which the pace anchored the vehicle (its first report)
        c_anchor = (pace._vehicles["uav1"][0] - clock._t0) * clock.speedup
        checked = 0
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            c = clock.now()
            w, tau = reports[-1]  # appended before the pace hears it: never older than its
            age = time.monotonic() - w
            if age < STALE_S:
                assert c - c_anchor <= tau + LEAD_S + min(age, EXTRAPOLATE_S) + 0.02, (c, tau)
                checked += 1
            time.sleep(0.003)
    finally:
        stop.set()
        th.join()
        clock.close()
    assert checked > 0 and c_anchor >= c_first
    assert clock.slip > 0.0  # it was held: the vehicle ran at half speed


def test_a_clock_in_lockstep_and_paced_at_once_is_refused() -> None:
    with pytest.raises(ValueError):
        Clock(1.0, lockstep=VehicleClockPace(), pace=VehicleClockPace())


@pytest.mark.slow
def test_vehicles_slower_than_the_station_are_flown_the_plan_at_their_own_pace(tmp_path):
    """Mocks at x1.6 against a station at x2, without lockstep, monitor on: the vehicles'
    clocks run at 0.8 x the station's (as PX4 SIH SITL's do against wall time). The mission
    clock follows them: over the mission each vehicle's own clock advances as the mission
    clock does (within the lead and the link's latency; at the station's pace it would fall
    2.6 s behind over the 13 s), the plan is flown, and every vehicle ends landed and
    disarmed by its own telemetry."""
    base = free_block(70)
    plan = out_and_back_plan(taskless(mission_on_ports(base)))
    result, flight, log, _monitor, states = fly_watched(
        plan, 2.0, tmp_path, base + BUS_OFFSET, mock_speedup=1.6, lockstep=False)
    assert result.stage == "done" and result.ok, (result.problems, result.lost)
    assert flight.pace is not None and flight.clock.lockstep is None
    horizon = plan.mission.horizon
    for vid, v in log.vehicles.items():
        a = v.attitude  # [mission t at arrival, vehicle boot s, ...]
        mission = a[(a[:, 0] >= 0.0) & (a[:, 0] <= horizon)]
        assert len(mission) > 20, vid
        drift = (mission[-1, 0] - mission[0, 0]) - (mission[-1, 1] - mission[0, 1])
        assert abs(drift) < 0.5, (vid, drift)
    assert flight.clock.slip > 0.0
    assert all(s.safe for s in states.values()), [s.describe() for s in states.values()]
    assert not result.airborne
