"""The estimate: ArduPilot's EKF_STATUS_REPORT (issue 10 §6), PX4's ESTIMATOR_STATUS, a bad
estimate refusing arming, and PX4's realism (wander, landing drift, 1 Hz heartbeat, the mode
after auto-disarm) with the options that turn each off (issue 15)."""

from __future__ import annotations

import math
import statistics

import pytest
from sitl_gcs import InProcessSim, M

from sitl_mock.faults import FaultEvent, FaultSchedule

EKF = M.MAVLINK_MSG_ID_EKF_STATUS_REPORT
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def test_ardupilot_ekf_status_report_when_asked():
    sim = InProcessSim("ardupilot", ready_delay=3.0)
    sim.run(0.5)
    assert "EKF_STATUS_REPORT" not in sim.history  # ArduPilot streams nothing unasked
    assert sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, EKF, 200_000) == M.MAV_RESULT_ACCEPTED
    sim.run(0.4)
    assert sim.latest["EKF_STATUS_REPORT"].flags == 0x0400  # EKF_UNINITIALIZED at boot
    sim.run(1.0)
    assert sim.latest["EKF_STATUS_REPORT"].flags == 0x00A7  # constant position, no GPS
    sim.run(2.0)
    ekf = sim.latest["EKF_STATUS_REPORT"]
    assert ekf.flags == 0x033F  # attitude, velocity, position horiz rel/abs, vert, predicted
    assert ekf.pos_horiz_variance < 0.5 and ekf.velocity_variance < 0.5
    n = len(sim.history["EKF_STATUS_REPORT"])
    sim.run(2.0)
    assert len(sim.history["EKF_STATUS_REPORT"]) - n == 10  # 5 Hz


def test_ardupilot_ekf_status_report_in_the_extra3_stream():
    sim = InProcessSim("ardupilot")
    sim.run(1.5)
    sim.send(sim.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_EXTRA3, 4, 1))
    sim.run(1.0)
    assert sim.latest["EKF_STATUS_REPORT"].flags == 0x033F
    assert "BATTERY_STATUS" in sim.latest and "LOCAL_POSITION_NED" not in sim.latest
    sim.send(sim.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_POSITION, 10, 1))
    sim.run(1.0)
    assert "LOCAL_POSITION_NED" in sim.latest and "GLOBAL_POSITION_INT" in sim.latest


def test_ardupilot_refuses_estimator_status():
    sim = InProcessSim("ardupilot")
    sim.run(1.5)
    result = sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
                         500_000)
    assert result == M.MAV_RESULT_FAILED
    assert "No ap_message for mavlink id (230)" in sim.statustexts
    assert sim.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS) == \
        M.MAV_RESULT_FAILED
    sim.run(1.0)
    assert "ESTIMATOR_STATUS" not in sim.history


def test_ardupilot_bad_estimate_clears_the_flags_and_refuses_arming():
    sim = InProcessSim("ardupilot", bad_estimate=True)
    sim.run(2.0)
    assert sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, EKF, 200_000) == M.MAV_RESULT_ACCEPTED
    sim.run(0.5)
    ekf = sim.latest["EKF_STATUS_REPORT"]
    assert ekf.flags == 0x00A7 and not ekf.flags & M.EKF_POS_HORIZ_ABS
    assert ekf.pos_horiz_variance > 1.0
    assert sim.command(ARM, 1) == M.MAV_RESULT_FAILED
    assert "PreArm: Need Position Estimate" in sim.statustexts
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_FAILED  # GUIDED


def test_ardupilot_estimator_failure_in_flight_lands():
    faults = FaultSchedule([FaultEvent(14.0, "estimator_fail", "boot", duration=60.0)])
    sim = InProcessSim("ardupilot", faults=faults)
    sim.run(1.2)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    assert sim.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == M.MAV_RESULT_ACCEPTED
    assert sim.run(20.0, lambda: sim.t > 14.0)
    assert sim.mode() == "GUIDED" and not sim.ap.landed
    assert sim.run(2.0, lambda: sim.mode() == "LAND")
    assert sim.t == pytest.approx(15.0, abs=0.1)  # after 1 s of bad estimate
    assert any("EKF Failsafe" in s for s in sim.statustexts)


def test_px4_bad_estimate_clears_estimator_status_and_refuses_arming():
    sim = InProcessSim(bad_estimate=True)
    sim.run(2.0)
    st = sim.latest["ESTIMATOR_STATUS"]
    assert not st.flags & M.ESTIMATOR_POS_HORIZ_ABS
    assert sim.command(ARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("ekf2" in s for s in sim.statustexts)
    good = InProcessSim()
    good.run(2.0)
    assert good.latest["ESTIMATOR_STATUS"].flags & M.ESTIMATOR_POS_HORIZ_ABS


# --------------------------------------------------------------------------- PX4 realism
def px4_hover(ideal: bool, seed: int = 0, **cfg) -> InProcessSim:
    sim = InProcessSim(ideal=ideal, seed=seed, **cfg)
    sim.takeoff_px4(alt=5.0)
    sim.offboard_px4(0.0, 0.0, -5.0)
    sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000)
    sim.run(5.0)
    return sim


def test_px4_estimate_wanders_in_hover_and_the_controller_follows_it():
    dist, speed = [], []
    for seed in range(3):
        sim = px4_hover(ideal=False, seed=seed)
        n = len(sim.history["LOCAL_POSITION_NED"])
        sim.run(40.0)
        lp = [m for _, m in sim.history["LOCAL_POSITION_NED"][n:]]
        dist.append(statistics.median(math.hypot(m.x, m.y) for m in lp))
        speed.append(statistics.median(math.hypot(m.vx, m.vy) for m in lp))
    # real PX4 SIH: 0.3-0.4 m (median) at 0.25-0.33 m/s (issue 15); tolerance +-0.1
    assert 0.2 <= statistics.median(dist) <= 0.5, dist
    assert 0.15 <= statistics.median(speed) <= 0.43, speed
    ideal = px4_hover(ideal=True)
    n = len(ideal.history["LOCAL_POSITION_NED"])
    ideal.run(10.0)
    assert max(math.hypot(m.x, m.y) for _, m in ideal.history["LOCAL_POSITION_NED"][n:]) < 1e-3


def test_px4_heartbeat_stays_at_1_hz():
    sim = InProcessSim(ideal=False)
    sim.run(1.5)
    assert sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 50_000) == \
        M.MAV_RESULT_FAILED
    n = len(sim.history["HEARTBEAT"])
    sim.run(5.0)
    assert len(sim.history["HEARTBEAT"]) - n == 5
    ideal = InProcessSim(realism=frozenset({"wander"}))  # fixed_heartbeat off
    ideal.run(1.5)
    assert ideal.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT,
                         50_000) == M.MAV_RESULT_ACCEPTED
    n = len(ideal.history["HEARTBEAT"])
    ideal.run(1.0)
    assert len(ideal.history["HEARTBEAT"]) - n in (20, 21)


def land_after_offboard(**cfg) -> InProcessSim:
    sim = InProcessSim(**cfg)
    sim.takeoff_px4(alt=4.0)
    sim.offboard_px4(2.0, 0.0, -4.0)
    sim.run(8.0)
    assert sim.set_mode_px4(4, 6) == M.MAV_RESULT_ACCEPTED  # AUTO.LAND
    sim.stream = None
    assert sim.run(40, lambda: not sim.ap.armed)
    return sim


def test_px4_after_auto_disarm_reports_offboard_and_the_estimate_drifts():
    sim = land_after_offboard(ideal=False, seed=3)
    sim.run(1.05)
    assert sim.latest["HEARTBEAT"].custom_mode == 6 << 16  # OFFBOARD again, disarmed
    assert not sim.latest["HEARTBEAT"].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    true = sim.pos()
    sim.run(30.0)
    est = sim.ap.estimated_position_ned()
    assert sim.pos() == true  # sitting still
    assert 0.3 <= abs(est[2] - true[2]) <= 1.2  # up to 1.2 m vertically
    assert math.hypot(est[0] - true[0], est[1] - true[1]) <= 0.35  # 0.3 m sideways
    ideal = land_after_offboard(ideal=True)
    ideal.run(1.05)
    assert ideal.latest["HEARTBEAT"].custom_mode == (4 << 16) | (6 << 24)  # stays LAND
    ideal.run(30.0)
    assert ideal.ap.estimated_position_ned() == ideal.pos()


def test_px4_ready_to_arm_after_7_s_by_default():
    sim = InProcessSim(ready_delay=None)
    sim.run(6.8)
    assert sim.command(ARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    sim.run(0.3)
    assert sim.command(ARM, 1) == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("seed", [4, 5, 10])
def test_px4_landing_drift_never_moves_the_vehicle(seed):
    """Regression (flight2: "AUTO.LAND at 0.14 m rose to 0.5 m and flew 1.4 m north"): the
    estimate's error grows only while the airframe flies (on the ground, touched down before
    the land detector says so or spooling up, the EKF sees it at rest), and the post-landing
    drift, which starts once the land detector says landed, moves the estimate only: a landed
    PX4 left armed in Offboard with its setpoint on the ground is not lifted off by an estimate
    that drifts below the setpoint (FlightTask::_checkTakeoff's 0.2 m), and does not move.
    Before: seeds 4 and 5 took off again from their drifted estimate and flew 2.3 m / 1.0 m
    back towards their setpoint; with the wander alone still (no takeoff check fix) seed 10
    did so too (2.4 m)."""
    sim = InProcessSim("px4", ideal=False, seed=seed, params={"COM_DISARM_LAND": -1})
    sim.takeoff_px4(alt=2.0)
    sim.offboard_px4(0.0, 0.0, -2.0)
    sim.run(3.0)
    sim.stream = lambda: sim.setpoint(0.0, 0.0, 0.0)  # down to the ground and stay there
    assert sim.run(40.0, lambda: sim.ap.landed)
    assert sim.ap.est_err._bias_target is not None  # the drift begins with the landing
    touchdown = sim.pos()
    heights = []
    sim.run(30.0, lambda: heights.append(-sim.pos()[2]) and False)
    assert sim.ap.armed and sim.ap.landed and sim.mode() == "OFFBOARD"
    assert max(heights) < 0.01 and sim.pos() == touchdown  # it never left the ground
    est = sim.ap.estimated_position_ned()
    assert abs(est[2] - touchdown[2]) > 0.2  # while the estimate drifted (below and above)
