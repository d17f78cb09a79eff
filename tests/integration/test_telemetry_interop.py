"""Telemetry across the boundary: the estimator reports, PX4's fixed 1 Hz heartbeat and loss
detection from any message, and setpoints with a yaw rate."""

from __future__ import annotations

import math

import pytest
from interop import Flying, ScaledClock, connect, fleet, specs, wait_for

from vehicles.link import mavlink


@pytest.mark.parametrize("bad", [False, True])
def test_ardupilot_ekf_status_report_is_requested_and_decoded(bad):
    extra = ("--bad-estimate",) if bad else ()
    with fleet(specs(1, "ardupilot", extra=extra)) as f:
        drv = connect(f.urls[0], "ardupilot")
        try:
            # ArduPilot sends nothing it is not asked for: the driver asked for message 193
            est = wait_for(lambda: _settled(drv), "a settled EKF_STATUS_REPORT")
        finally:
            drv.close()
    assert est.source == "EKF_STATUS_REPORT"
    if not bad:
        assert est.ok and est.flags == 0x033F
    else:  # constant-position mode without an absolute position: the preflight names it
        assert not est.ok and not est.position_ok
        assert "EKF_POS_HORIZ_ABS" in est.missing and "EKF_CONST_POS_MODE" in est.bad
        assert "EKF_POS_HORIZ_ABS not set" in est.describe()


def _settled(drv):
    s = drv.state()
    e = s.estimator
    # the first second after boot ArduPilot reports EKF_UNINITIALIZED (0x0400)
    return e if e is not None and not e.flags & 0x0400 else None


def test_px4_bad_estimate_is_named_from_estimator_status():
    with fleet(specs(1, "px4", extra=("--bad-estimate",))) as f:
        drv = connect(f.urls[0], "px4")
        try:
            est = wait_for(lambda: drv.state().estimator, "ESTIMATOR_STATUS")
        finally:
            drv.close()
    assert est.source == "ESTIMATOR_STATUS" and not est.ok
    assert "ESTIMATOR_POS_HORIZ_ABS" in est.missing


def test_px4_heartbeat_stays_at_1_hz_and_loss_is_detected_from_any_message():
    clock = ScaledClock()
    with fleet(specs(1, "px4")) as f:
        drv = connect(f.urls[0], "px4", clock=clock)
        try:
            # PX4 refuses SET_MESSAGE_INTERVAL for HEARTBEAT: it stays at 1 Hz (issue 15)
            wait_for(lambda: _interval_known(drv), "five heartbeats")
            h = drv.state().link
            assert h.heartbeat_interval == pytest.approx(1.0, abs=0.2)
            assert h.loss_timeout == pytest.approx(2.5, abs=0.5)  # 2.5 heartbeat intervals
            # telemetry flows between heartbeats: never lost, the last message is recent
            for _ in range(40):
                h = drv.state().link
                assert not h.vehicle_lost, h.describe()
                assert h.message_age < h.heartbeat_interval
                clock_sleep(drv, 0.1)
            f.kill(0)
            lost = wait_for(lambda: (h := drv.state().link).vehicle_lost and h, "loss")
            assert lost.connected and lost.message_age > lost.loss_timeout
        finally:
            drv.close()


def _interval_known(drv) -> bool:
    return drv.link.heartbeat_interval() is not None and len(drv.link._hb_intervals) >= 4


def clock_sleep(drv, seconds: float) -> None:
    drv.link.clock_sleep(seconds)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_yaw_rate_setpoints_are_flown(autopilot):
    """An 11-column row sends the yaw rate (type mask 0): the autopilot echoes it in
    POSITION_TARGET_LOCAL_NED and the heading turns at that rate with the yaw target."""
    rate = 0.5  # rad/s, NED (clockwise)
    with fleet(specs(1, autopilot)) as f:
        drv = connect(f.urls[0], autopilot)
        targets = []
        drv.link.add_listener(lambda m, t: targets.append(m)
                              if m.get_type() == "POSITION_TARGET_LOCAL_NED" else None)
        if autopilot == "ardupilot":  # ArduPilot streams it only when asked
            drv.autopilot.request_telemetry(
                drv.commander, {mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 5.0})
        try:
            with Flying(drv, altitude=3.0) as fly:
                n, e, d = fly.target[:3]
                t0 = drv.clock.now()
                yaw0 = drv.state().attitude.yaw  # ENU

                def row():
                    yaw = (t0 - drv.clock.now()) * -rate  # NED yaw advancing at the rate
                    return [n, e, d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, rate]

                fly.target = None
                fly.stream.row = row
                echo = wait_for(lambda: next((m for m in reversed(targets)
                                              if not m.type_mask & 2048
                                              and abs(m.yaw_rate - rate) < 1e-6), None),
                                "the yaw rate in POSITION_TARGET_LOCAL_NED")
                assert not echo.type_mask & 1024  # the yaw too
                clock_sleep(drv, 4.0)  # two radians
                turned = _wrap(yaw0 - drv.state().attitude.yaw)  # ENU is counter-clockwise
                expected = rate * (drv.clock.now() - t0)
                assert abs(_wrap(turned - expected)) < math.radians(20), (turned, expected)
        finally:
            drv.close()


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
