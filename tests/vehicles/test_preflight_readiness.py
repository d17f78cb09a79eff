"""Arming readiness as each autopilot reports it: PX4's constant-position mode at rest,
SYS_STATUS ``MAV_SYS_STATUS_PREARM_CHECK`` on PX4 (health only) and ArduPilot (present,
enabled, health), through the flavours' ``preflight_problems``."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from vehicles.autopilots import PX4, ArduPilot
from vehicles.frames import Geodetic
from vehicles.state import PREARM_CHECK, EstimatorStatus, StateTracker

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
GOOD = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 256 | 512  # PX4 at rest with GNSS, before const-pos
CONST_POS = 128
LANDED, IN_AIR = mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_IN_AIR


def _msg(m):
    return MAV.decode(bytearray(m.pack(MAV)))


def _tracker(autopilot) -> StateTracker:
    return StateTracker("uav1", ORIGIN, autopilot.decode_mode)


def _landed(tr: StateTracker, state: int, t: float) -> None:
    tr(_msg(MAV.extended_sys_state_encode(0, state)), t)


def _estimator(tr: StateTracker, flags: int, t: float) -> None:
    tr(_msg(MAV.estimator_status_encode(0, flags, 0, 0, 0, 0, 0, 0, 0, 0)), t)


def _sys_status(tr: StateTracker, present: int, enabled: int, health: int, t: float) -> None:
    tr(_msg(MAV.sys_status_encode(present, enabled, health, 0, 16000, 0, 90, 0, 0, 0, 0, 0, 0)),
       t)


def test_px4_constant_position_mode_at_rest_is_not_a_fault_but_in_the_air_it_is() -> None:
    """Stock PX4's EKF sets ESTIMATOR_CONST_POS_MODE whenever the vehicle is at rest (with
    GNSS in use): on the ground that passes; the same flag in the air is refused."""
    px4 = PX4()
    tr = _tracker(px4)
    _landed(tr, LANDED, 0.0)
    _estimator(tr, GOOD | CONST_POS, 0.1)
    s = tr.snapshot()
    assert s.estimator.ok and s.estimator.held_at_rest and s.estimator.position_ok
    assert px4.preflight_problems("uav1", s) == []
    assert "constant-position mode at rest" in s.estimator.describe()
    _landed(tr, IN_AIR, 0.2)
    _estimator(tr, GOOD | CONST_POS, 0.3)
    (line,) = px4.preflight_problems("uav1", tr.snapshot())
    assert line == ("uav1: estimator not healthy (ESTIMATOR_STATUS: "
                    "ESTIMATOR_CONST_POS_MODE set)"), line
    # on the ground the other faults still count
    _landed(tr, LANDED, 0.4)
    _estimator(tr, GOOD & ~16 | CONST_POS | 1024, 0.5)
    (line,) = px4.preflight_problems("uav1", tr.snapshot())
    assert "ESTIMATOR_POS_HORIZ_ABS not set" in line and "ESTIMATOR_GPS_GLITCH set" in line
    assert "CONST_POS" not in line


def test_ardupilot_constant_position_mode_is_a_fault_on_the_ground() -> None:
    """ArduPilot's EKF3 sets EKF_CONST_POS_MODE only without position aiding: refused even
    on the ground (the mock's estimator failure; EKF_STATUS_REPORT)."""
    at_rest = EstimatorStatus.decode("EKF_STATUS_REPORT", GOOD | CONST_POS, on_ground=True)
    assert not at_rest.ok and at_rest.bad == ("EKF_CONST_POS_MODE",)


def test_px4_prearm_bit_in_health_only() -> None:
    """PX4 never marks the pre-arm bit present or enabled; its health bit is "can arm in the
    current mode". Clear in Hold: refused with PX4's reason; set: passes; no SYS_STATUS
    yet, or another mode: nothing to say."""
    px4 = PX4()
    tr = _tracker(px4)
    assert px4.prearm_problem("uav1", tr.snapshot()) is None
    tr(_msg(MAV.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1,
                                 4 << 16 | 3 << 24, mavlink.MAV_STATE_STANDBY)), 0.0)
    _landed(tr, LANDED, 0.0)
    _estimator(tr, GOOD | CONST_POS, 0.0)  # good (at rest) from t = 0
    _sys_status(tr, 0, 0, PREARM_CHECK, 2.1)
    assert px4.preflight_problems("uav1", tr.snapshot()) == []
    tr(_msg(MAV.statustext_encode(3, b"Preflight Fail: ekf2 missing data")), 2.15)
    _sys_status(tr, 0, 0, 0, 2.2)
    (line,) = px4.preflight_problems("uav1", tr.snapshot())
    assert line == ("uav1: PX4 reports it cannot arm in AUTO.LOITER (SYS_STATUS pre-arm check "
                    "not passed: Preflight Fail: ekf2 missing data)"), line
    # in OFFBOARD without a stream (PX4 after an offboard flight's auto-disarm) the bit is
    # about a mode the flight does not arm in: no verdict
    tr(_msg(MAV.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1,
                                 6 << 16, mavlink.MAV_STATE_STANDBY)), 2.3)
    assert tr.snapshot().mode == "OFFBOARD" and px4.prearm_problem("uav1", tr.snapshot()) is None


def test_a_prearm_report_from_before_the_estimate_was_good_is_no_verdict() -> None:
    """The autopilot's arming checks follow its estimate at their own rate: a clear bit in a
    SYS_STATUS less than 2 s after the estimator turned good (or while it is bad: the
    estimator line says so) is not refused; 2 s on, it is."""
    px4 = PX4()
    tr = _tracker(px4)
    tr(_msg(MAV.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1,
                                 4 << 16 | 3 << 24, mavlink.MAV_STATE_STANDBY)), 0.0)
    _landed(tr, LANDED, 0.0)
    _estimator(tr, 1 | 4 | 32, 0.0)  # booting: no horizontal position yet
    _sys_status(tr, 0, 0, 0, 0.5)
    assert px4.prearm_problem("uav1", tr.snapshot()) is None
    _estimator(tr, GOOD, 10.0)  # ready at t = 10
    _estimator(tr, GOOD, 10.5)
    _sys_status(tr, 0, 0, 0, 10.9)  # sent before PX4's checks caught up
    s = tr.snapshot()
    assert s.estimator_ok_since == 10.0 and px4.preflight_problems("uav1", s) == []
    _sys_status(tr, 0, 0, 0, 12.5)
    assert px4.prearm_problem("uav1", tr.snapshot()) is not None


def test_a_cannot_arm_report_before_the_verdict_counts_is_awaited() -> None:
    """The connection waits while an autopilot says "cannot arm" in a report that does not
    count yet; not while the estimate is bad (the estimator line refuses), nor once the bit
    is set or the verdict counts."""
    px4 = PX4()
    tr = _tracker(px4)
    tr(_msg(MAV.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1,
                                 4 << 16 | 3 << 24, mavlink.MAV_STATE_STANDBY)), 0.0)
    _landed(tr, LANDED, 0.0)
    _estimator(tr, 1 | 4 | 32, 0.0)  # booting
    _sys_status(tr, 0, 0, 0, 0.5)
    assert not px4.prearm_awaited(tr.snapshot())  # the estimate is bad: nothing to wait for
    _estimator(tr, GOOD, 10.0)
    _sys_status(tr, 0, 0, 0, 10.9)
    assert px4.prearm_awaited(tr.snapshot())
    _sys_status(tr, 0, 0, PREARM_CHECK, 11.4)  # it can arm: no wait
    assert not px4.prearm_awaited(tr.snapshot())
    _sys_status(tr, 0, 0, 0, 11.9)
    assert px4.prearm_awaited(tr.snapshot())
    _sys_status(tr, 0, 0, 0, 12.4)  # the verdict counts: the preflight refuses
    s = tr.snapshot()
    assert not px4.prearm_awaited(s) and px4.prearm_problem("uav1", s) is not None
    ap = ArduPilot()
    tr = _tracker(ap)
    _estimator(tr, GOOD, 0.0)
    _sys_status(tr, PREARM_CHECK, PREARM_CHECK, 0, 1.0)
    assert ap.prearm_awaited(tr.snapshot())
    _sys_status(tr, PREARM_CHECK, 0, 0, 1.5)  # ARMING_CHECK 0: it does not check
    assert not ap.prearm_awaited(tr.snapshot())


def test_ardupilot_prearm_bit_present_enabled_health() -> None:
    """ArduPilot: enabled and not healthy refuses (with its PreArm: text); not enabled
    (ARMING_CHECK 0) says nothing; healthy passes."""
    ap = ArduPilot()
    tr = _tracker(ap)
    _estimator(tr, GOOD, 0.0)  # the estimate good from t = 0 (any estimator report)
    _sys_status(tr, PREARM_CHECK, PREARM_CHECK, PREARM_CHECK, 2.0)
    assert ap.preflight_problems("uav1", tr.snapshot()) == []
    tr(_msg(MAV.statustext_encode(2, b"PreArm: Need Position Estimate")), 2.05)
    _sys_status(tr, PREARM_CHECK, PREARM_CHECK, 0, 2.1)
    (line,) = ap.preflight_problems("uav1", tr.snapshot())
    assert line == "uav1: ArduPilot's pre-arm checks fail (SYS_STATUS: PreArm: Need Position " \
                   "Estimate)", line
    _sys_status(tr, PREARM_CHECK, 0, 0, 2.2)
    assert ap.prearm_problem("uav1", tr.snapshot()) is None
