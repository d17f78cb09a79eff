"""Safety on the vehicles themselves (issue 10 §3, §4, §6 and the GCS-loss policy), on the mocks
with the monitor ON, every vehicle's end state asked of the mock: the geofence stops a setpoint
outside the workspace (each flavour's own way), a plan faster than a vehicle's own parameters is
refused, lowered parameters lower the replanner's limits, the GCS-loss failsafe is set for the
flight and put back, a bad estimate is refused naming its flags, and a PX4 left in OFFBOARD by
its last flight is put in Hold before it is armed again.

Ports: a block per test from tests/ports.py: mocks at base + i, the test's bus at base + 50.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from fly_support import (
    end_states,
    fly_watched,
    mission_on_ports,
    out_and_back,
    out_and_back_plan,
    start_mocks,
    taskless,
)
from ports import free_block

from executor.flight.flight import Flight, FlightOptions
from executor.log.flightlog import read_flight_log
from executor.monitor.monitor import MonitorOptions, attach
from vehicles.driver import VehicleDriver

pytestmark = pytest.mark.slow
SPEEDUP = 5.0
BUS_OFFSET = 50


def _set_mode_commands(v, params: list[float]) -> list[dict]:
    return [c for c in v.commands if c["command"] == "MAV_CMD_DO_SET_MODE"
            and c["params"][1:1 + len(params)] == params]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_setpoint_outside_the_fence_is_stopped_by_the_vehicle(tmp_path, autopilot) -> None:
    """uav1 is sent 3 m north from t = 3 s, through the workspace's north face (y = 3.5 m):
    the fence uploaded at preflight stops it. PX4 (GF_ACTION 2): "Failsafe activated", Hold at
    its stopping point just beyond the fence (it overshoots and comes back, as PX4's position
    controller does); ArduPilot (FENCE_ACTION 4): refuses the targets outside the fence,
    "Polygon fence breached", BRAKE. Either way the executor releases it (its autopilot took
    it), and lands it at the end of the flight: nobody flies it."""
    base = free_block(70)
    mission = taskless(mission_on_ports(base, autopilot))
    plan = out_and_back_plan(mission)
    ws = mission.world.workspace
    ts = mission.ts
    t0 = 3.0
    start = plan.trajectories["uav1"].sample(t0)[0]
    away = out_and_back("uav1", start, ts, 6.0, np.array([0.0, 3.0, 0.0]), yaw=0.3,
                        hover=0.0, move=6.0)
    away = replace(away, t=away.t + t0)

    spliced: list[int] = []
    # uav1's own reports, vehicle NED: (clock t, x north) of its position, of its position
    # target (POSITION_TARGET_LOCAL_NED: in its hold, where the autopilot holds it)
    own: dict[str, list[tuple[float, float]]] = {"position": [], "target": []}

    def setup(flight, monitor) -> None:
        def tick(t) -> None:  # t = 1 s: splice at 3 s (the hook sees the latest tick only)
            if t.k is not None and t.k >= 20 and not spliced and \
                    "uav1" in flight.mission_segments:
                spliced.append(flight.splice("uav1", away, t0))
        flight.add_tick_callback(tick)

        def reports(msg, t) -> None:
            s = flight.streamer
            if s is None or s.mission_start is None:
                return
            t -= s.clock_of(s.mission_start)  # mission time, as the log's
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                own["position"].append((t, msg.x))
            elif kind == "POSITION_TARGET_LOCAL_NED":
                own["target"].append((t, msg.x))
        flight.drivers["uav1"].link.add_listener(reports)

    # the monitor watches and publishes, but does not replan the test's own splice away;
    # uav1's estimator hover wander off: with it the estimate (what PX4's fence judges) may
    # cross the fence up to ~0.3 m early, before a setpoint beyond it has gone out (measured
    # once under load: the breach at setpoint y 3.47), so the flight would not show what the
    # test is about
    result, flight, log, monitor, states = fly_watched(
        plan, SPEEDUP, tmp_path, base + BUS_OFFSET, setup=setup,
        extra={"uav1": ["--realism-off=wander"]},
        monitor_options=MonitorOptions(prebuild=False, lost_timeout=5.0, replan=False))
    # every vehicle got the workspace as its fence, read back, before arming
    fences = {e.vehicle: e for e in log.events_of("fence")}
    assert set(fences) == set(mission.vehicle_ids), fences
    for vid, e in fences.items():
        assert e.fields["vertices"] == 4 and e.fields["action"] == "hold"
        assert e.fields["max_altitude"] == pytest.approx(ws.hi[2], abs=0.05), e.fields
        arm = [c for c in log.vehicles[vid].commands
               if c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM" and c["params"][0] == 1.0]
        assert arm and e.t < arm[0]["t"], vid
    v1 = log.vehicles["uav1"]
    assert away.p[:, 1].max() > ws.hi[1] + 1.5  # the test sends it well outside
    if autopilot == "px4":
        assert v1.setpoint_p[:, 1].max() > ws.hi[1]  # and setpoints beyond the fence were sent
    else:  # ArduCopter breaches on its own position (AC_Fence, no margin) and tracks GUIDED
        # targets with ~0 lag, so it may breach before a target beyond the fence went out
        assert v1.setpoint_p[:, 1].max() > ws.hi[1] - 0.2, v1.setpoint_p[:, 1].max()
        assert v1.position[:, 1].max() > ws.hi[1], v1.position[:, 1].max()
    hold = flight.drivers["uav1"].autopilot.hold_mode
    assert result.lost == ["uav1"], result.lost
    assert hold in v1.mode, set(v1.mode)
    if autopilot == "px4":  # (ArduPilot's "Polygon fence breached" is a NOTICE, not shown)
        assert any("Failsafe activated" in e.text for e in log.events_of("statustext", "uav1"))
    (rec,) = log.events_of("recover", "uav1")
    assert "landing it too" in rec.text
    if autopilot == "px4":
        # stopped: at most PX4's overshoot beyond the fence, and back at its stopping point
        # before it was landed (the setpoints went 1.7 m beyond): the mean position of its last
        # second before the landing within 0.2 m of its autopilot's own hold target
        # (POSITION_TARGET_LOCAL_NED, vehicle NED x = north), which is just beyond the fence
        assert v1.position[:, 1].max() < ws.hi[1] + 1.5, v1.position[:, 1].max()
        t_land = rec.t
        before = v1.position[(v1.t > t_land - 1.0) & (v1.t < t_land), 1]
        pos = np.array(own["position"])
        tgt = np.array(own["target"])
        pos = pos[(pos[:, 0] > t_land - 1.0) & (pos[:, 0] < t_land), 1]
        tgt = tgt[(tgt[:, 0] > t_land - 1.0) & (tgt[:, 0] < t_land), 1]
        assert before.size and pos.size and tgt.size
        assert abs(pos.mean() - tgt.mean()) < 0.2, (pos.mean(), tgt.mean())
        north_of_ned = before.mean() - pos.mean()  # the vehicle's local origin, mission frame
        assert ws.hi[1] < tgt.mean() + north_of_ned < ws.hi[1] + 1.0, tgt.mean() + north_of_ned
        assert before.mean() < ws.hi[1] + 1.0, before
    for s in states.values():
        assert s.safe, s.describe()
    assert not result.airborne


def test_a_plan_faster_than_a_vehicles_own_parameters_is_refused(tmp_path) -> None:
    """uav2's MPC_XY_VEL_MAX is lowered to 0.4 m/s; the plan moves it at 0.62 m/s: refused at
    preflight naming the vehicle, the parameter, its value and the plan's figure; bad input
    (exit 2); nothing armed."""
    base = free_block(70)
    plan = out_and_back_plan(mission_on_ports(base))
    result, _flight, log, _m, states = fly_watched(
        plan, SPEEDUP, tmp_path, base + BUS_OFFSET,
        extra={"uav2": ["--param", "MPC_XY_VEL_MAX=0.4"]})
    assert result.stage == "plan gate" and result.bad_input, result
    (line,) = result.problems
    assert line.startswith("uav2: MPC_XY_VEL_MAX = 0.4 m/s: the plan's horizontal speed is "
                           "0.62 m/s at t="), line
    for v in log.vehicles.values():
        assert not any(c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM" for c in v.commands)
    assert all(s.safe for s in states.values())


def test_lowered_parameters_lower_the_replanners_limits(tmp_path) -> None:
    """uav1's MPC_XY_VEL_MAX 0.8 m/s and MPC_ACC_HOR_MAX 0.9 m/s²: the plan still fits, and
    the monitor's replanner never plans uav1 beyond them (per axis: 0.8/√2, 0.9/√2); uav2 is
    capped at its own (PX4 defaults: 12 m/s leaves the relaxed 2 m/s, 5 m/s² gives 5/√2)."""
    base = free_block(70)
    plan = out_and_back_plan(mission_on_ports(base))
    result, flight, _log, monitor, _states = fly_watched(
        plan, SPEEDUP, tmp_path, base + BUS_OFFSET,
        options=FlightOptions(preflight_only=True),
        extra={"uav1": ["--param", "MPC_XY_VEL_MAX=0.8", "--param", "MPC_ACC_HOR_MAX=0.9"]})
    assert result.ok and result.stage == "preflight", result.problems
    lim = flight.vehicle_limits["uav1"]  # (float32 on the wire)
    assert (lim.horizontal_speed, lim.horizontal_accel) == pytest.approx((0.8, 0.9))
    capped = monitor.replanner.limits("uav1")
    assert np.all(capped.velocity.hi[:2] <= 0.8 / math.sqrt(2) + 1e-6)
    assert np.all(capped.velocity.lo[:2] >= -0.8 / math.sqrt(2) - 1e-6)
    assert np.all(capped.acceleration.hi[:2] <= 0.9 / math.sqrt(2) + 1e-6)
    relaxed = plan.mission.vehicle("uav2").replan_limits
    other = monitor.replanner.limits("uav2")
    assert np.allclose(other.velocity.hi, relaxed.velocity.hi)
    assert np.allclose(other.acceleration.hi[:2],
                       np.minimum(relaxed.acceleration.hi[:2], 5.0 / math.sqrt(2)))


def test_the_gcs_loss_failsafe_is_set_for_the_flight_and_put_back(tmp_path) -> None:
    """Where a vehicle has no ground-station-loss failsafe (PX4 NAV_DLL_ACT 0, ArduPilot
    FS_GCS_ENABLE 0: their defaults) the flight sets Land (3, 5) and puts 0 back afterwards;
    a vehicle with its own (uav3: NAV_DLL_ACT 2, Return) keeps it."""
    base = free_block(70)
    mission = mission_on_ports(base, ["px4", "ardupilot", "px4"])
    plan = out_and_back_plan(mission)
    after: dict = {}

    def read_back() -> None:
        for vid, name in (("uav1", "NAV_DLL_ACT"), ("uav2", "FS_GCS_ENABLE"),
                          ("uav3", "NAV_DLL_ACT")):
            v = mission.vehicle(vid)
            drv = VehicleDriver(vid, v.url, v.autopilot, mission.world.origin)
            drv.open()
            try:
                assert drv.link.wait_heartbeat(5.0)
                after[vid] = drv.read_params([name], retries=5)[name]
            finally:
                drv.close()

    result, _flight, log, _m, _states = fly_watched(
        plan, SPEEDUP, tmp_path, base + BUS_OFFSET,
        options=FlightOptions(preflight_only=True), before_probe=read_back,
        extra={"uav3": ["--param", "NAV_DLL_ACT=2"]})
    assert result.ok, result.problems
    texts = {vid: [e.text for e in log.events_of("gcs_failsafe", vid)]
             for vid in mission.vehicle_ids}
    assert texts["uav1"][0].startswith("uav1: no GCS-loss failsafe was configured: set for "
                                       "this flight"), texts["uav1"]
    assert "GCS loss: land after 10 s" in texts["uav1"][0]  # NAV_DLL_ACT 3, COM_DL_LOSS_T
    assert "GCS loss: land after 5 s" in texts["uav2"][0]  # FS_GCS_ENABLE 5, FS_GCS_TIMEOUT
    assert len(texts["uav3"]) == 1 and "as configured on the vehicle: GCS loss: rtl after " \
        "10 s" in texts["uav3"][0], texts["uav3"]
    assert any(t.startswith("uav1: restored NAV_DLL_ACT 0") for t in texts["uav1"]), texts
    assert any(t.startswith("uav2: restored") and "FS_GCS_ENABLE 0" in t
               for t in texts["uav2"]), texts
    assert after == {"uav1": 0, "uav2": 0, "uav3": 2}, after


def test_a_bad_estimate_is_refused_naming_the_flags(tmp_path) -> None:
    """ArduPilot's EKF_STATUS_REPORT (requested: ArduPilot refuses ESTIMATOR_STATUS) with a bad
    estimate: preflight refuses uav2 saying which flags; nothing is armed."""
    base = free_block(70)
    plan = out_and_back_plan(mission_on_ports(base, "ardupilot"))
    result, _flight, log, _m, states = fly_watched(
        plan, SPEEDUP, tmp_path, base + BUS_OFFSET, extra={"uav2": ["--bad-estimate"]})
    assert not result.ok and result.stage == "preflight", result
    text = "; ".join(result.problems)
    assert "uav2: estimator not healthy (EKF_STATUS_REPORT:" in text, text
    assert "EKF_POS_HORIZ_ABS not set" in text and "EKF_CONST_POS_MODE set" in text, text
    assert not any(p.startswith(("uav1", "uav3")) for p in result.problems), result.problems
    for v in log.vehicles.values():
        assert not any(c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM" for c in v.commands)
    assert all(s.safe for s in states.values())


def test_a_px4_left_in_offboard_by_its_last_flight_holds_before_it_is_armed(tmp_path) -> None:
    """Real PX4 reports OFFBOARD again after the auto-disarm that ends an offboard flight. The
    next flight on the same vehicles commands Hold (AUTO.LOITER) first, then enters OFFBOARD
    with its stream running, then arms; both flights end disarmed on the ground."""
    base = free_block(70)
    mission = mission_on_ports(base)
    # the first flight lands where its Ctrl-C found it (and the estimate drifts on the ground):
    # the second accepts that much, as an operator would write in the mission file
    mission = mission.model_copy(update={"vehicles": tuple(
        v.model_copy(update={"home_tolerance": 1.5}) for v in mission.vehicles)})
    plan = out_and_back_plan(mission)
    fleet, _specs = start_mocks(plan, SPEEDUP, tmp_path)
    from executor.bus.bus import Bus

    bus = Bus.open(plan.mission.name, listen=[f"tcp/127.0.0.1:{base + BUS_OFFSET}"])
    try:
        for n, level_at in ((1, 20), (2, None)):
            flight = Flight(plan, options=FlightOptions(speedup=SPEEDUP,
                                                        lockstep=fleet.lockstep_path),
                            log_path=tmp_path / f"flight{n}.mcap")
            monitor = attach(flight, plan, bus, MonitorOptions(prebuild=False,
                                                               lost_timeout=5.0))

            def tick(t, flight=flight, level_at=level_at) -> None:
                if flight.interrupt_level == 0 and (
                        (level_at is not None and t.k is not None and t.k >= level_at)
                        or (level_at is None and flight.phase in ("takeoff", "transit"))):
                    flight.interrupt()
            flight.add_tick_callback(tick)
            try:
                result = flight.run()
            finally:
                monitor.close()
            assert result.interrupted == 1 and not result.airborne, result
            states = end_states(plan)
            assert all(s.safe for s in states.values()), [s.describe() for s in states.values()]
            if n == 1:
                assert all(s.mode == "OFFBOARD" for s in states.values()), states
    finally:
        bus.close()
        fleet.stop()
    log = read_flight_log(tmp_path / "flight2.mcap")
    assert len(log.events_of("hold_first")) == 3
    for vid, v in log.vehicles.items():
        hold = _set_mode_commands(v, [4.0, 3.0])
        offboard = _set_mode_commands(v, [6.0])
        arm = [c for c in v.commands if c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM"
               and c["params"][0] == 1.0]
        assert hold and offboard and arm, vid
        assert hold[0]["t"] < offboard[0]["t"] < arm[0]["t"], vid
