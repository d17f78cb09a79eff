"""Gates that fit a hovering multirotor (issue 15 §4): the averaged transit gate (position and
heading), its timeout naming the drone and how far, the settled home hold before LAND, and the
preflight's home tolerance. Ports from tests/ports.py."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from fly_support import (
    ARMING_TO_MISSION_NO_WANDER,
    check_arming_offset,
    fly_with_mocks,
    mission_on_ports,
    out_and_back_plan,
)
from ports import free_block

from executor.flight.flight import FlightOptions
from executor.flight.gates import ArrivalGate, SettleGate, home_gap, wrap
from vehicles.frames import enu_to_geodetic

# ---- the gates alone ---------------------------------------------------------------------------


def _feed(gate: ArrivalGate, vid: str, t: np.ndarray, p: np.ndarray, yaw: np.ndarray,
          stop_when_arrived: bool = True) -> float | None:
    for ti, pi, yi in zip(t, p, yaw, strict=True):
        gate.add(vid, float(ti), pi, float(yi))
        if stop_when_arrived and gate.arrived(vid):
            return float(ti)
    return None


def test_arrival_gate_averages_estimator_jitter_away() -> None:
    """Zero-mean jitter of 0.25 m per axis and 0.5 m/s: an instantaneous 0.3 m & 0.3 m/s gate
    almost never passes; the averaged gate passes within its window and a bit."""
    rng = np.random.default_rng(3)
    goal = np.array([1.0, 2.0, 1.5])
    t = np.arange(0, 10, 0.02)
    p = goal + rng.normal(0.0, 0.25, (len(t), 3))
    yaw = 0.3 + rng.normal(0.0, 0.05, len(t))
    v = np.gradient(p, t, axis=0)
    instant = (np.linalg.norm(p - goal, axis=1) < 0.3) & (np.linalg.norm(v, axis=1) < 0.3)
    assert instant.mean() < 0.01
    gate = ArrivalGate({"uav1": (goal, 0.3)}, window=1.0, tolerance=0.3, max_speed=0.4)
    t_pass = _feed(gate, "uav1", t, p, yaw)
    assert t_pass is not None and t_pass <= 1.2  # as soon as the window is covered


def test_arrival_gate_needs_position_heading_rest_and_coverage() -> None:
    goal = np.array([0.0, 0.0, 1.0])
    t = np.arange(0, 3, 0.05)
    ones = np.ones(len(t))
    cases = {
        "0.5 m off": (goal + [0.5, 0, 0], 0.0 * ones),
        "20° off": (np.repeat(goal[None], len(t), 0), math.radians(20) * ones),
        "moving 0.6 m/s": (goal + np.outer(0.6 * (t - 1.5), [1, 0, 0]), 0.0 * ones),
    }
    for what, (p, yaw) in cases.items():
        gate = ArrivalGate({"d": (goal, 0.0)}, window=1.0, tolerance=0.3,
                           yaw_tolerance=math.radians(10), max_speed=0.4)
        p = np.broadcast_to(p, (len(t), 3))
        assert _feed(gate, "d", t, p, yaw) is None, what
    gate = ArrivalGate({"d": (goal, 0.0)}, window=1.0)
    short = t[t < 0.7]
    assert _feed(gate, "d", short, np.repeat(goal[None], len(short), 0),
                 np.zeros(len(short))) is None  # not a whole window yet
    text = ArrivalGate({"d": (goal, 0.0)}, window=1.0, tolerance=0.3)
    _feed(text, "d", t, np.repeat((goal + [0, 0.45, 0])[None], len(t), 0),
          math.radians(25) * ones, stop_when_arrived=False)
    line = text.describe("d")
    assert line.startswith("d: 0.45 m away (tolerance 0.30 m), heading 25° off (tolerance 10°)")
    # headings average on the circle: ±179° is 180°, not 0°
    wrapgate = ArrivalGate({"d": (goal, math.pi)}, window=1.0)
    yaws = np.where(np.arange(len(t)) % 2, math.radians(179), math.radians(-179))
    assert _feed(wrapgate, "d", t, np.repeat(goal[None], len(t), 0), yaws) is not None
    assert abs(wrap(math.radians(179) - math.radians(-179))) < 0.05


def test_settle_gate_needs_the_home_box_and_rest() -> None:
    box = (np.array([0.0, 0.0, 0.0]), np.array([1.2, 1.2, 2.0]))
    t = np.arange(0, 3, 0.05)
    gate = SettleGate({"d": box}, window=1.0, max_speed=0.25)
    for ti in t:
        gate.add("d", ti, np.array([1.4, 0.6, 1.0]))  # 0.2 m outside
    assert not gate.settled("d") and gate.describe("d").startswith("d: 0.20 m outside")
    gate = SettleGate({"d": box}, window=1.0, max_speed=0.25)
    for ti in t:
        gate.add("d", ti, np.array([0.6, 0.6, 1.0]) + [0.0, 0.3 * ti, 0.0])  # drifting
    assert not gate.settled("d")
    gate = SettleGate({"d": box}, window=1.0, max_speed=0.25)
    for ti in t:
        gate.add("d", ti, np.array([0.6, 0.6, 1.0]))
    assert gate.settled("d")


# ---- on the mocks ------------------------------------------------------------------------------


pytestmark_slow = pytest.mark.slow


@pytestmark_slow
def test_mission_starts_at_the_first_samples_heading_after_the_whole_transit(tmp_path) -> None:
    """The mocks boot facing north (ENU π/2); the plans start at yaw 0.3, 0.7, 1.1 rad. The
    mission clock starts only after the whole transit, with each heading within 10°."""
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    result, flight, log = fly_with_mocks(plan, 5.0, tmp_path)
    assert result.ok, result.problems
    (transit,) = log.events_of("transit")
    duration = float(re.search(r"\(([\d.]+) s\)", transit.text).group(1))
    assert 0.0 - transit.t >= duration  # mission time 0 comes after the transit's end
    for vid, v in log.vehicles.items():
        k = int(np.argmin(np.abs(v.t)))
        yaw0 = float(plan.trajectories[vid].yaw[0])
        assert abs(wrap(v.yaw[k] - yaw0)) < math.radians(10.0) + 0.02, (vid, v.yaw[k], yaw0)
        assert abs(wrap(v.yaw[0] - math.pi / 2)) < 0.05  # it did start facing north
        assert np.linalg.norm(v.position[k] - plan.trajectories[vid].p[0]) < 0.4


@pytestmark_slow
def test_transit_with_turbulence_completes(tmp_path) -> None:
    """Wind with turbulence from boot, on top of the PX4 estimator's own hover wander: the
    drones wander at their first samples, the averaged gate still lets the mission start and
    the flight end. The disturbance is the one this test had on the earlier mock (1.5 m/s
    wind, 1 m/s turbulence on a drag of 0.3 /s: 0.45 m/s² steady, 0.3 m/s² turbulent), scaled
    to the PX4 SIH-like airframe's drag of 1 /s, where the same wind pushes 3.3 times harder."""
    faults = tmp_path / "turbulence.yaml"
    faults.write_text("clock: boot\nevents:\n  - {at: 0, kind: wind, speed: 0.45, "
                      "bearing_deg: 45, turbulence: 0.3}\n")
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path,
                                          extra={"*": ["--faults", str(faults)]})
    assert result.stage == "done" and not result.lost, result.problems
    (transit,) = log.events_of("transit")
    duration = float(re.search(r"\(([\d.]+) s\)", transit.text).group(1))
    # the gate did not wait for luck: 10 s beyond the transit and PX4's own takeoff (spool-up
    # COM_SPOOLUP_TIME 1 s and the takeoff ramp MPC_TKO_RAMP_T 3 s before it climbs at the
    # setpoints' pace; the earlier mock climbed at once)
    px4_takeoff = 4.0
    assert -transit.t < duration + px4_takeoff + 10.0
    for vid, v in log.vehicles.items():
        assert not v.armed[-1], vid


@pytestmark_slow
def test_transit_timeout_names_the_drone_and_how_far_and_lands(tmp_path) -> None:
    opts = FlightOptions(arrive_tolerance=0.001, arrive_timeout=2.0)
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    states: dict = {}
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path, options=opts, probe=states)
    assert not result.ok and result.stage == "takeoff"
    (problem,) = result.problems
    assert problem.startswith("transit: not at the first sample after"), problem
    for vid in plan.mission.vehicle_ids:
        assert re.search(rf"{vid}: [\d.]+ m away \(tolerance 0.00 m\), heading \d+° off",
                         problem), problem
    assert all(s.safe for s in states.values()), [s.describe() for s in states.values()]
    assert log.events_of("landed")


@pytestmark_slow
def test_final_landing_waits_until_settled_in_the_home_box(tmp_path) -> None:
    """A push of 1.5 m at the very end of the mission: LAND waits until uav1 is back inside its
    home box (mean position), then lands it there."""
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    # arming clock: mission time 0 is ARMING_TO_MISSION_NO_WANDER after arming; push 0.4 s
    # before the end, in the middle of the window the test needs (the last second of the
    # mission, before the landing starts: asserted below from the flown positions). On a
    # loaded machine the ground station's own latency between arming and the transit moves
    # mission time 0 on the arming clock by up to +0.6 s (7.53-7.81 s measured at load 10):
    # the check allows what still puts the push inside that window.
    # (the estimator's hover wander off: with it the arrival gate passes whenever the wandering
    # estimate happens to be within its tolerance, moving mission time 0 on the push's arming
    # clock by up to a second, 7.5-8.3 s measured; the settle gate's averaging of the wander is
    # test_transit_with_turbulence_completes's subject)
    push = f"--push={ARMING_TO_MISSION_NO_WANDER + plan.mission.horizon - 0.4:.2f},0,-1.5,0"
    states: dict = {}
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path, probe=states, extra={
        "uav1": [push], "*": ["--realism-off=wander"]})
    assert result.ok, result.problems
    check_arming_offset(log, tolerance=0.6, expected=ARMING_TO_MISSION_NO_WANDER)
    v = log.vehicles["uav1"]
    box = plan.mission.vehicle("uav1").home
    land = [c for c in v.commands if c["command"] == "MAV_CMD_DO_SET_MODE"
            and c["params"][1:3] == [4.0, 6.0]]
    assert land
    t_land = land[0]["t"] - land[0]["elapsed"]
    out = (v.position[:, 0] < box.min[0]) & (v.t > plan.mission.horizon - 1.0)
    assert out.any(), "the push did not take uav1 out of its home box"
    t_back = v.t[out].max()
    assert t_land > t_back, (t_land, t_back)  # landed only once back in the box
    # landed in its home box, up to the estimate's drift on the ground (home_tolerance: what
    # the next flight's preflight accepts)
    last = v.position[-1]
    gap = home_gap(box.lo, box.hi, last, footprint=True)
    assert gap <= plan.mission.vehicle("uav1").home_tolerance, (last, gap)
    assert all(s.safe for s in states.values())


@pytestmark_slow
def test_preflight_tolerates_ground_drift_up_to_home_tolerance(tmp_path) -> None:
    mission = mission_on_ports(free_block(70))
    plan = out_and_back_plan(mission)
    box = mission.vehicle("uav2").home
    tol = float(getattr(mission.vehicle("uav2"), "home_tolerance", 0.5))
    g = enu_to_geodetic(mission.world.origin, (box.max[0] + 0.6 * tol, box.center[1], 0.0))
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path,
                                          homes={"uav2": (g.lat, g.lon, g.alt)},
                                          options=FlightOptions(preflight_only=True))
    assert result.ok and result.stage == "preflight", result.problems
    notes = [e for e in log.events_of("preflight") if e.vehicle == "uav2"]
    assert notes and f"within home_tolerance {tol:g} m" in notes[0].text
    assert notes[0].fields["home_gap"] == pytest.approx(0.6 * tol, abs=0.02)


def test_arrival_gate_waits_for_a_drone_turning_through_its_heading() -> None:
    """A drone sweeping through its goal heading at 40°/s has a mean heading within the
    tolerance over the window but has not arrived (it overshoots); once it holds, it has."""
    goal = np.array([0.0, 0.0, 1.0])
    t = np.arange(0, 1.5, 0.02)
    p = np.repeat(goal[None], len(t), 0)
    sweep = math.radians(40.0) * (t - 1.0)  # through 0 at t = 1 s, ≤ 10° mean over [0.5, 1.5]
    gate = ArrivalGate({"d": (goal, 0.0)}, window=1.0, yaw_tolerance=math.radians(10))
    assert _feed(gate, "d", t, p, sweep) is None
    assert "turning 40°/s" in gate.describe("d")
    still = ArrivalGate({"d": (goal, 0.0)}, window=1.0, yaw_tolerance=math.radians(10))
    assert _feed(still, "d", t, p, np.full(len(t), math.radians(5))) is not None
