"""``executor fly`` against sitl_mock on loopback: whole flights, refusals, failsafes, timing.

Ports: a block per test from tests/ports.py. Speedups where they do not weaken the check
(never for the stream-timing test).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from fly_support import (
    deviation,
    end_states,
    fly_with_mocks,
    mission_on_ports,
    out_and_back,
    out_and_back_plan,
    read_setpoint_log,
    start_mocks,
)
from ports import free_block

from executor.flight.flight import Flight, FlightOptions
from executor.log.flightlog import read_flight_log
from vehicles.autopilots import PX4
from vehicles.driver import VehicleDriver
from vehicles.frames import LocalFrame, enu_to_geodetic

pytestmark = pytest.mark.slow
TOL = 0.5  # m, flown vs planned without disturbances, with a wander-free estimate
# the tests that check tracking to TOL turn the PX4 mock's estimator wander off (real PX4's
# estimate wanders 0.3-0.4 m in hover: that floor is what test_flight_tracking.py measures);
# its 1 Hz heartbeat, landing drift and mode-after-disarm stay on
NO_WANDER = {"*": ["--realism-off=wander"]}


def _check_complete_flight(result, flight, log, plan) -> None:
    assert result.ok, result.problems
    assert result.stage == "done" and not result.lost
    assert not log.truncated
    horizon = plan.mission.horizon
    ts = plan.mission.ts
    for vid, traj in plan.trajectories.items():
        v = log.vehicles[vid]
        # flown within TOL of the plan over the whole mission
        assert deviation(v, traj, 0.0, horizon) < TOL, vid
        # telemetry for the whole flight: from before the start until after the landing
        span = v.telemetry_span["LOCAL_POSITION_NED"]
        assert span[0] < 0.0 and span[1] > horizon, (vid, span)
        gaps = np.diff(v.t)
        assert gaps.max() < 0.5, (vid, gaps.max())
        assert v.telemetry_counts["HEARTBEAT"] > 0 and v.telemetry_counts["ATTITUDE"] > 0
        # every mission tick sent once, in order, on one clock for all vehicles; a tick the
        # machine starved the streamer of is skipped and counted, never bunched
        mission = np.array([p == "mission" for p in v.setpoint_phase]) & (v.setpoint_t > -1e-6)
        k = np.round(v.setpoint_t[mission] / ts).astype(int)
        n = int(round(horizon / ts))
        assert np.all(np.diff(k) >= 1), vid
        # tick 0 too: sent, or skipped and counted (a starved first tick is a skipped one)
        missing = set(range(n + 1)) - set(k.tolist())
        assert len(missing) <= flight.streamer.skipped, (vid, sorted(missing),
                                                         flight.streamer.skipped)
        assert np.allclose(v.setpoint_t[mission], k * ts, atol=1e-6)
        # the setpoint sent at tick k is the plan's sample p_d(t_k), matched by tick (a skipped
        # tick leaves a gap in the rows sent, it does not shift the later ones)
        rows = mission.nonzero()[0]
        n = int(round(horizon / ts)) + 1
        inside = k < min(n, len(traj.p))
        rows, kk = rows[inside], k[inside]
        assert len(rows) >= n - flight.streamer.skipped, (vid, len(rows), n)
        assert np.allclose(v.setpoint_p[rows], traj.p[kk], atol=1e-9)
        # and its NED form is the vehicle-frame image of the ENU one
        frame = flight.drivers[vid].frame
        assert np.allclose(v.setpoint_ned[rows, 0:3],
                           frame.position_to_vehicle(traj.p[kk]), atol=1e-6)
        # the velocity sent is v + w·b̂ (vehicles.velocity_bias): the plan's vertical
        # velocity as it is, the horizontal one plus a term of at most 0.8 m/s
        v_ned = v.setpoint_ned[rows, 3:6]
        rv = frame.vector_to_vehicle(traj.v[kk])
        assert np.allclose(v_ned[:, 2], rv[:, 2], atol=1e-6), vid
        extra = np.linalg.norm(v_ned[:, :2] - rv[:, :2], axis=1)
        # weighted by w = clip((0.5 − |ψ̇|) / 0.3, 0, 1) of the ψ̇ sent: none in a fast turn
        # (the weight itself: tests/vehicles/test_velocity_bias.py)
        w = np.clip((0.5 - np.abs(v.setpoint_yaw_rate[rows])) / 0.3, 0.0, 1.0)
        assert np.all(extra <= 0.8 * w + 1e-9), (vid, float((extra - 0.8 * w).max()))
        # the acceleration sent is a + k·v (drag feed-forward, k >= 0 per tick)
        a_ned = v.setpoint_ned[rows, 6:9]
        ra = frame.vector_to_vehicle(traj.a[kk])
        rv = frame.vector_to_vehicle(traj.v[kk])
        moving = np.linalg.norm(rv, axis=1) > 0.05
        k = np.sum((a_ned - ra) * rv, axis=1)[moving] / np.sum(rv * rv, axis=1)[moving]
        assert np.all(k >= -1e-9) and np.all(k <= 3.0), (vid, k.min(), k.max())
        assert np.allclose(a_ned[moving], ra[moving] + k[:, None] * rv[moving], atol=1e-6)
        # landed and disarmed at the end
        assert not v.armed[-1]
    kinds = [e.kind for e in log.events]
    assert kinds.index("armed") < kinds.index("mission_start") < kinds.index("landed")


def _drag_records(path: Path) -> dict[str, list[dict]]:
    """The /vehicles/<id>/drag records of a flight log (k, residual lag, samples)."""
    import json

    from mcap.reader import make_reader

    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith("/drag"):
                out.setdefault(channel.topic.split("/")[2], []).append(json.loads(message.data))
    return out


def test_px4_fleet_flies_the_plan(tmp_path: Path) -> None:
    plan = out_and_back_plan(mission_on_ports(free_block(70), "px4"))
    result, flight, log = fly_with_mocks(plan, 5.0, tmp_path, extra=NO_WANDER)
    _check_complete_flight(result, flight, log, plan)
    # the drag estimate of every vehicle is in the log (1 Hz), and it moved off its start
    drag = _drag_records(tmp_path / "flight.mcap")
    assert set(drag) == set(plan.mission.vehicle_ids)
    for vid, rows in drag.items():
        assert rows[-1]["samples"] > 0 and rows[-1]["k"] > 0.0, (vid, rows[-1])
    # offboard entry is not attempted before the stream has run for >= 1 s
    for vid, v in log.vehicles.items():
        offboard = [c for c in v.commands if c["command"] == "MAV_CMD_DO_SET_MODE"
                    and c["params"][1] == 6.0]
        assert offboard and offboard[0]["result"] == "MAV_RESULT_ACCEPTED"
        sent_at = offboard[0]["t"] - offboard[0]["elapsed"]
        assert sent_at - v.setpoint_t[0] >= 1.0, vid
        arm = [c for c in v.commands if c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM"]
        assert arm[0]["t"] - arm[0]["elapsed"] > offboard[0]["t"]


def test_ardupilot_fleet_with_different_homes(tmp_path: Path) -> None:
    mission = mission_on_ports(free_block(70), "ardupilot")
    plan = out_and_back_plan(mission)
    origin = mission.world.origin
    # homes away from the starts' ground projections, on different ground heights
    shifts = {"uav1": (0.3, -0.2, 0.0), "uav2": (-0.4, 0.3, 0.6), "uav3": (0.2, 0.4, -0.5)}
    homes = {}
    for v in mission.vehicles:
        dx, dy, dz = shifts[v.id]
        g = enu_to_geodetic(origin, (v.start[0] + dx, v.start[1] + dy, dz))
        homes[v.id] = (g.lat, g.lon, g.alt)
    result, flight, log = fly_with_mocks(plan, 5.0, tmp_path, homes=homes, extra=NO_WANDER)
    _check_complete_flight(result, flight, log, plan)
    for vid, (dx, dy, dz) in shifts.items():
        frame = flight.drivers[vid].frame
        start = np.asarray(mission.vehicle(vid).start)
        # GPS_GLOBAL_ORIGIN carries 1e-7 degrees: ~1 cm resolution
        assert np.allclose(frame.offset, start + [dx, dy, 0.0] + [0, 0, dz - start[2]],
                           atol=0.01)
        v = log.vehicles[vid]
        assert abs(v.position[0, 2] - dz) < 0.1  # it stood on its own ground
        takeoff = [c for c in v.commands if c["command"] == "MAV_CMD_NAV_TAKEOFF"]
        assert takeoff and takeoff[0]["params"][6] == pytest.approx(start[2] - dz, abs=0.1)


def test_refuses_a_vehicle_outside_its_home_box(tmp_path: Path) -> None:
    mission = mission_on_ports(free_block(70), "px4")
    plan = out_and_back_plan(mission)
    box = mission.vehicle("uav2").home
    # uav2 boots 0.8 m east of its home box (on the ground: the box's z range does not count)
    g = enu_to_geodetic(mission.world.origin, (box.max[0] + 0.8, box.center[1], 0.0))
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path,
                                          homes={"uav2": (g.lat, g.lon, g.alt)})
    assert not result.ok and result.stage == "preflight"
    (problem,) = result.problems
    assert problem.startswith("uav2: 0.80 m outside its home box"), problem
    assert "horizontal footprint" in problem
    assert not any(c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM"
                   for v in log.vehicles.values() for c in v.commands)


def test_a_vehicle_whose_autopilot_says_it_cannot_arm_is_refused_at_preflight(
        tmp_path: Path) -> None:
    """PX4's own pre-arm verdict (SYS_STATUS) decides at preflight, however long the steps
    before it took: the connection waits for a verdict that counts, so nothing is armed."""
    plan = out_and_back_plan(mission_on_ports(free_block(70), "px4"))
    opts = FlightOptions(min_battery=0.0)  # not our threshold: the autopilot's
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path, options=opts,
                                          extra={"uav3": ["--battery-percent", "4"]})
    assert not result.ok and result.stage == "preflight", (result.stage, result.problems)
    text = " ".join(result.problems)
    assert "uav3: PX4 reports it cannot arm in AUTO.LOITER" in text, text
    assert not any(p.startswith(("uav1", "uav2")) for p in result.problems), result.problems
    for vid, v in log.vehicles.items():
        assert not any(c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM" for c in v.commands), vid
        assert not np.any(v.armed), vid


class BatteryThresholdRaisedBeforeArming(Flight):
    """uav3's BAT_EMERGEN_THR is raised above its charge between the preflight and arming
    (as another ground station could): PX4 then refuses the arm command itself."""

    def take_control(self) -> None:
        self.drivers["uav3"].set_param("BAT_EMERGEN_THR", 0.25)
        super().take_control()


def test_a_vehicle_refusing_to_arm_is_reported_and_nothing_takes_off(tmp_path: Path) -> None:
    plan = out_and_back_plan(mission_on_ports(free_block(70), "px4"))
    opts = FlightOptions(min_battery=0.0)  # let it reach arming; the autopilot refuses
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path, options=opts,
                                          extra={"uav3": ["--battery-percent", "20"]},
                                          flight_class=BatteryThresholdRaisedBeforeArming)
    assert not result.ok and result.stage == "arming", (result.stage, result.problems)
    text = " ".join(result.problems)
    assert "uav3: arming refused" in text and "Battery too low" in text
    assert "MAV_RESULT_TEMPORARILY_REJECTED" in text
    assert log.events_of("arm_refused", "uav3")
    for vid, v in log.vehicles.items():
        assert not any(c["command"] == "MAV_CMD_NAV_TAKEOFF" for c in v.commands)
        assert np.all(v.position[:, 2] < 0.05), vid  # never left the ground
        assert not v.armed[-1], vid
        assert not any(p == "transit" for p in v.setpoint_phase)


def test_interrupt_holds_then_lands(tmp_path: Path) -> None:
    plan = out_and_back_plan(mission_on_ports(free_block(70), "px4"))

    def setup(flight) -> None:
        def tick(t) -> None:
            if t.k == 60 and flight.interrupt_level == 0:  # mission t = 3 s
                flight.interrupt()
        flight.add_tick_callback(tick)

    states: dict = {}
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path, setup=setup, probe=states)
    assert result.interrupted == 1 and not result.ok
    assert not log.truncated  # closed cleanly
    kinds = [e.kind for e in log.events]
    assert kinds.index("interrupt") < kinds.index("hold") < kinds.index("land") \
        < kinds.index("landed")
    t_int = log.events_of("interrupt")[0].t
    for vid, v in log.vehicles.items():
        modes = [c["params"][1:3] for c in v.commands if c["command"] == "MAV_CMD_DO_SET_MODE"]
        assert modes[-2:] == [[4.0, 3.0], [4.0, 6.0]], vid  # AUTO.LOITER, then AUTO.LAND
        assert not v.armed[-1]
        # on the ground by its own landed state (the estimate drifts after touchdown: the
        # height is no proof), asked on a fresh link
        assert states[vid].safe, states[vid].describe()
        # it did not fly the rest of the plan: no mission setpoint after the interrupt
        mission = np.array([p == "mission" for p in v.setpoint_phase])
        assert not np.any(v.setpoint_t[mission] > t_int + 0.5), vid  # it reacts within ticks


def test_takeover_is_noticed_the_others_continue_and_splice(tmp_path: Path) -> None:
    """uav1's pilot switches to Hold mid-mission; uav3 is re-routed by a splice."""
    mission = mission_on_ports(free_block(70), "px4")
    plan = out_and_back_plan(mission)
    ts = mission.ts
    sent: dict[str, float] = {}
    ticks: list = []
    at7 = plan.trajectories["uav3"].sample(7.0)[0]
    new3 = out_and_back("uav3", at7, ts, mission.horizon - 7.0,
                        np.array([0.0, 0.8, 0.5]), yaw=1.1, hover=0.0, move=3.0)
    new3.t = new3.t + 7.0  # from t = 7 s: 0.8 m north and 0.5 m up from where it is

    def setup(flight) -> None:
        def tick(t) -> None:
            ticks.append(t)
            if t.k == 80 and "takeover" not in sent:  # t = 4 s
                drv = flight.drivers["uav1"]
                link = drv.link
                sent["takeover"] = flight.clock.now()
                link.send(link.mav.command_long_encode(
                    link.target_system, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0))  # AUTO.LOITER
            if t.k == 100 and "splice" not in sent:  # t = 5 s
                sent["splice"] = flight.splice("uav3", new3, 7.0)

        def event(ev) -> None:
            if ev.kind == "offboard_lost":
                sent["noticed"] = ev.t  # the executor clock when it was noticed

        flight.add_tick_callback(tick)
        flight.add_event_callback(event)

    result, flight, log = fly_with_mocks(plan, 2.0, tmp_path, setup=setup, extra=NO_WANDER)
    assert result.lost == ["uav1"] and not result.ok and result.stage == "done"
    # noticed from the next heartbeat: PX4 sends them at 1 Hz whatever is asked (the test
    # written for a 20 Hz mock expected < Ts), so within one heartbeat interval (+ 2 ticks)
    interval = flight.drivers["uav1"].link.heartbeat_interval()
    assert interval is not None and 0.5 < interval < 1.5, interval
    assert sent["noticed"] - sent["takeover"] <= interval + 2 * ts, (sent, interval)
    lost = log.events_of("offboard_lost", "uav1")
    assert len(lost) == 1 and 4.0 - 0.2 <= lost[0].t <= 4.0 + interval + 2 * ts
    v1 = log.vehicles["uav1"]
    assert np.all(v1.setpoint_t <= lost[0].t + ts)  # streaming to it stopped at once
    assert v1.mode[-1] == "AUTO.LOITER" and v1.armed[-1]  # left alone, with its pilot
    # the others flew on and landed
    v2 = log.vehicles["uav2"]
    assert deviation(v2, plan.trajectories["uav2"], 0.0, mission.horizon) < TOL
    assert not v2.armed[-1]
    # uav3 flew the plan until 7 s, then the spliced trajectory
    assert sent["splice"] == 140
    v3 = log.vehicles["uav3"]
    assert deviation(v3, plan.trajectories["uav3"], 0.0, 7.0) < TOL
    assert deviation(v3, new3, 7.0, mission.horizon) < TOL
    m3 = np.array([p == "mission" for p in v3.setpoint_phase]) & (v3.setpoint_t > -1e-6)
    k3 = np.round(v3.setpoint_t[m3] / ts).astype(int)
    p3 = v3.setpoint_p[m3]
    # the last tick sent before the splice (139, unless the machine skipped it) is the old plan's
    # sample, a tick after it the new trajectory's
    kb, ka = k3[k3 < 140].max(), k3[k3 >= 200].min()
    assert 130 <= kb and ka <= 210, (kb, ka)
    assert np.allclose(p3[k3 == kb][0], plan.trajectories["uav3"].p[kb])
    assert np.allclose(p3[k3 == ka][0], new3.sample(ka * ts)[0])
    # the tick callback saw states of every vehicle on (nearly) every tick
    mission_ticks = [t for t in ticks if t.k is not None and 0 <= t.k <= 260]
    assert len(mission_ticks) > 0.9 * 261
    assert all(set(t.states) == {"uav1", "uav2", "uav3"} for t in mission_ticks)
    assert "uav1" not in mission_ticks[-1].active


def test_setpoint_stream_keeps_absolute_deadlines(tmp_path: Path) -> None:
    """One continuous stream on the absolute grid w₀ + j·Ts/K: each vehicle's setpoints carry
    consecutive streamer ticks j whose clock times are c₀ + j·Ts exactly (no drift), every tick
    from a vehicle's first setpoint to its last was sent or counted skipped (never bunched), and
    the mock received every one sent. The cadence's jitter (p50/p99/max against the wall clock)
    depends on the other processes of a shared machine: bench/fly_bench.py measures it."""
    plan = out_and_back_plan(mission_on_ports(free_block(70), "px4"))
    result, flight, log = fly_with_mocks(plan, 5.0, tmp_path, setpoint_logs=True)
    assert result.ok, result.problems
    ts = plan.mission.ts
    skipped = flight.streamer.skipped
    for vid in plan.trajectories:
        v = log.vehicles[vid]
        ticks, t = v.setpoint_tick, v.setpoint_t
        assert len(ticks) > 13.0 / ts, vid  # at least the whole mission
        assert np.all(np.diff(ticks) >= 1), vid  # each tick once, in order
        assert int(np.sum(np.diff(ticks) - 1)) <= skipped, (vid, skipped)  # gaps = skipped
        # the clock time of tick j is c0 + j·Ts: no drift over the flight
        assert np.ptp(t - ticks * ts) < 1e-6, vid
        received = read_setpoint_log(tmp_path / f"setpoints-{vid}.txt", accepted_only=False)
        assert len(received) >= len(ticks), (vid, len(received), len(ticks))


# the flight marks mission time `at` s with a file (its own tick callback), so that the test
# signals it then, however late a loaded machine runs it (not a wall-time guess)
KILL_SCRIPT = textwrap.dedent("""
    import pathlib, sys
    sys.path.insert(0, {support!r})
    from fly_support import mission_on_ports, out_and_back_plan
    from executor.flight.flight import Flight, FlightOptions
    plan = out_and_back_plan(mission_on_ports({port}, "px4"))
    flight = Flight(plan, options=FlightOptions(speedup={k}), log_path={log!r})
    marker = pathlib.Path({marker!r})
    def tick(t):
        if t.k is not None and t.t >= {at} and not marker.exists():
            marker.touch()
    flight.add_tick_callback(tick)
    flight.run()
""")


def wait_for_marker(proc: subprocess.Popen, marker: Path, timeout: float = 60.0) -> None:
    """Until the flight under test has marked its mission time (KILL_SCRIPT)."""
    deadline = time.monotonic() + timeout
    while not marker.exists():
        assert proc.poll() is None, f"the flight ended (exit {proc.returncode}) before the mark"
        assert time.monotonic() < deadline, "the mission never reached the mark"
        time.sleep(0.01)


def test_sigkill_mid_flight_log_readable_and_failsafe(tmp_path: Path) -> None:
    port, k = free_block(70), 5.0
    plan = out_and_back_plan(mission_on_ports(port, "px4"))
    log_path = tmp_path / "killed.mcap"
    fleet, _ = start_mocks(plan, k, tmp_path)
    try:
        marker = tmp_path / "at-5s"
        script = KILL_SCRIPT.format(support=str(Path(__file__).parent), port=port, k=k,
                                    log=str(log_path), marker=str(marker), at=5.0)
        proc = subprocess.Popen([sys.executable, "-c", script], cwd=str(tmp_path),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_for_marker(proc, marker)  # 5 s of mission
            # the observers listen from the moment the ground station is gone: the failsafe
            # comes 1.3 s of vehicle time after the last setpoint and the landing and its
            # auto-disarm ~5 s later (0.3 s and 1 s of wall time at K = 5), after which PX4
            # reports its user-intended mode (OFFBOARD) again, so a late observer on a busy
            # machine would see nothing but that
            modes: dict[str, list[str]] = {vid: [] for vid in plan.mission.vehicle_ids}
            drivers = {}
            for vid in plan.mission.vehicle_ids:  # all at once: each lands on its own clock
                drv = drivers[vid] = VehicleDriver(vid, plan.mission.vehicle(vid).url, "px4",
                                                   plan.mission.world.origin)

                def on_heartbeat(m, t, seen=modes[vid]) -> None:
                    if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                        seen.append(PX4().decode_mode(m.base_mode, m.custom_mode)[0])

                drv.link.add_listener(on_heartbeat)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(5)
            for drv in drivers.values():  # the ports are free now
                drv.open()
        finally:
            if proc.poll() is None:
                proc.kill()
        # the ground station died: the vehicles' own failsafes take over. PX4's offboard
        # loss (COM_OF_LOSS_T) goes to COM_OBL_RC_ACT 0 — Position mode, which without RC
        # holds and descends —, and the data-link-loss failsafe the executor set for the
        # flight (NAV_DLL_ACT was 0: set to 3, Land) stays set, as nobody restored it
        deadline = time.monotonic() + 40.0 / k  # 40 s of simulated time at most
        try:
            for vid, drv in drivers.items():
                assert drv.link.wait_heartbeat(5.0), vid
                assert drv.read_params(["NAV_DLL_ACT"])["NAV_DLL_ACT"] == 3, vid
            while time.monotonic() < deadline and any(d.state().armed
                                                      for d in drivers.values()):
                time.sleep(0.05)
        finally:
            for drv in drivers.values():
                drv.close()
        log = read_flight_log(log_path)
        assert log.truncated
        assert log.mission_start is not None
        for vid, v in log.vehicles.items():
            assert v.t.max() > 2.0, vid  # telemetry of the mission up to the last chunk
            assert v.setpoint_t.max() > 2.0
        for vid, seen in modes.items():
            flown = [m for m in seen if m != "OFFBOARD"]
            assert flown and flown[0] in ("POSCTL", "AUTO.LOITER", "AUTO.LAND"), (vid, seen)
        states = end_states(plan)
        assert all(st.safe for st in states.values()), [st.describe() for st in states.values()]
    finally:
        fleet.stop()


def test_frames_of_mock_vehicles_match_their_homes(tmp_path: Path) -> None:
    """The origin each mock reports is its home: the frame offset is the home in ENU."""
    mission = mission_on_ports(free_block(70), "px4")
    plan = out_and_back_plan(mission)
    result, flight, _log = fly_with_mocks(plan, 5.0, tmp_path,
                                          options=FlightOptions(preflight_only=True))
    assert result.ok and result.stage == "preflight"
    for v in mission.vehicles:
        frame: LocalFrame = flight.drivers[v.id].frame
        assert np.allclose(frame.offset, [v.start[0], v.start[1], 0.0], atol=0.01)
        assert math.isclose(frame.heading_offset, 0.0, abs_tol=1e-5)


def test_sigterm_holds_lands_and_closes_the_log(tmp_path: Path) -> None:
    """The real signal path: SIGTERM to the executor mid-mission."""
    port, k = free_block(70), 5.0
    plan = out_and_back_plan(mission_on_ports(port, "px4"))
    log_path = tmp_path / "term.mcap"
    fleet, _ = start_mocks(plan, k, tmp_path)
    try:
        marker = tmp_path / "at-2s"
        script = KILL_SCRIPT.format(support=str(Path(__file__).parent), port=port, k=k,
                                    log=str(log_path), marker=str(marker), at=2.0)
        proc = subprocess.Popen([sys.executable, "-c", script], cwd=str(tmp_path),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_for_marker(proc, marker)  # 2 s into the mission
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
        states = end_states(plan)
    finally:
        fleet.stop()
    log = read_flight_log(log_path)
    assert not log.truncated
    kinds = [e.kind for e in log.events]
    assert kinds.index("mission_start") < kinds.index("interrupt") < kinds.index("hold") \
        < kinds.index("landed")
    t_int = log.events_of("interrupt")[0].t
    for vid, v in log.vehicles.items():
        assert not v.armed[-1] and states[vid].safe, (vid, states[vid].describe())
        mission = np.array([p == "mission" for p in v.setpoint_phase])
        assert not np.any(v.setpoint_t[mission] > t_int + 0.5), vid  # it reacts within ticks
    # the GCS-loss failsafe set for the flight was put back once they were disarmed
    assert len(log.events_of("gcs_failsafe")) >= 2 * len(plan.mission.vehicle_ids)
