"""Setpoint encoding with and without yaw rate, the NED conversion of rows, the ArduPilot
estimator report (EKF_STATUS_REPORT) and its flags in the state, and loss detection that does
not depend on the heartbeat rate."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from fake_vehicle import FakeVehicle, ardupilot_dialect
from ports import free_block, free_port

from vehicles.driver import (
    TYPE_MASK_PVA_YAW,
    TYPE_MASK_PVA_YAW_RATE,
    VehicleDriver,
    telemetry_rates,
)
from vehicles.frames import Geodetic, LocalFrame, enu_to_geodetic
from vehicles.link import MavLink, mavlink
from vehicles.signing import SigningConfig
from vehicles.state import EstimatorStatus, StateTracker

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
DECODER = mavlink.MAVLink(None)


def _decode(buf: bytes):
    return DECODER.decode(bytearray(buf))


def _driver(url: str | None = None, **kw) -> VehicleDriver:
    url = url or f"udpin://127.0.0.1:{free_port()}"
    drv = VehicleDriver("uav1", url, "px4", ORIGIN, sysid=3, **kw)
    drv.link.open()
    return drv


def test_ten_columns_leave_the_yaw_rate_out() -> None:
    drv = _driver()
    try:
        msg = _decode(drv.encode_setpoint(1234, np.arange(10.0)))
    finally:
        drv.close()
    assert msg.type_mask == TYPE_MASK_PVA_YAW == 2048 and msg.yaw_rate == 0.0
    assert (msg.x, msg.vx, msg.afx, msg.yaw) == (0.0, 3.0, 6.0, 9.0)
    assert msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and msg.target_system == 3


def test_eleven_columns_send_the_yaw_rate() -> None:
    drv = _driver()
    try:
        row = np.r_[np.arange(10.0), -0.75]
        msg = _decode(drv.encode_setpoint(1, row))
        nan_rate = _decode(drv.encode_setpoint(2, np.r_[np.arange(10.0), math.nan]))
        with pytest.raises(ValueError, match="10 or 11"):
            drv.encode_setpoint(3, np.arange(9.0))
    finally:
        drv.close()
    assert msg.type_mask == TYPE_MASK_PVA_YAW_RATE == 0
    assert msg.yaw_rate == pytest.approx(-0.75) and msg.yaw == 9.0
    assert nan_rate.type_mask == TYPE_MASK_PVA_YAW and nan_rate.yaw_rate == 0.0


def test_setpoints_are_signed_on_a_signed_link() -> None:
    drv = _driver(signing=SigningConfig(bytes(range(32))))
    try:
        buf = drv.encode_setpoint(1, np.zeros(11))
    finally:
        drv.close()
    assert buf[2] & 1 and len(buf) == 12 + buf[1] + 13


def test_rows_to_vehicle_flip_the_yaw_rate() -> None:
    frame = LocalFrame.between(ORIGIN, enu_to_geodetic(ORIGIN, (10.0, -5.0, 0.0)))
    enu = np.array([[1.0, 2.0, 3.0, 0.5, 0.0, 0.1, 0.0, 0.2, 0.0, 0.3, 0.4],
                    [0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, -0.1, -1.0, -0.2]])
    ned = frame.rows_to_vehicle(enu)
    assert ned.shape == (2, 11)
    assert np.allclose(ned[:, 10], [-0.4, 0.2])  # CCW in ENU = CW negative in NED
    assert np.allclose(ned[:, 0:3], frame.position_to_vehicle(enu[:, 0:3]))
    assert np.allclose(ned[:, 3:6], frame.vector_to_vehicle(enu[:, 3:6]))
    assert np.allclose(ned[:, 9], frame.yaw_to_vehicle(enu[:, 9]))
    ten = frame.rows_to_vehicle(enu[:, :10])
    assert ten.shape == (2, 10) and np.allclose(ten, ned[:, :10])
    with pytest.raises(ValueError):
        frame.rows_to_vehicle(np.zeros((2, 9)))
    # a yaw turning at +0.4 rad/s in ENU: the NED yaw after dt moves by −0.4·dt
    dt = 0.1
    later = frame.yaw_to_vehicle(enu[0, 9] + 0.4 * dt) - frame.yaw_to_vehicle(enu[0, 9])
    assert later == pytest.approx(ned[0, 10] * dt)


# ---- the estimator -----------------------------------------------------------------------------

GOOD = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 256 | 512


def test_ekf_flags_decode() -> None:
    ok = EstimatorStatus.decode("EKF_STATUS_REPORT", GOOD)
    assert ok.ok and ok.position_ok and ok.missing == () and ok.bad == ()
    no_gps = EstimatorStatus.decode("EKF_STATUS_REPORT", GOOD & ~16 | 128)
    assert not no_gps.ok and no_gps.missing == ("EKF_POS_HORIZ_ABS",)
    assert no_gps.bad == ("EKF_CONST_POS_MODE",)
    assert no_gps.describe() == ("EKF_STATUS_REPORT: EKF_POS_HORIZ_ABS not set; "
                                 "EKF_CONST_POS_MODE set")
    # bit 1024 means different things in the two reports
    assert EstimatorStatus.decode("EKF_STATUS_REPORT", GOOD | 1024).bad == ("EKF_UNINITIALIZED",)
    assert EstimatorStatus.decode("ESTIMATOR_STATUS", GOOD | 1024).bad == (
        "ESTIMATOR_GPS_GLITCH",)
    glitch = EstimatorStatus.decode("EKF_STATUS_REPORT", GOOD | 32768)
    assert glitch.bad == ("EKF_GPS_GLITCHING",) and glitch.position_ok and not glitch.ok


def test_tracker_keeps_the_decoded_ekf_report() -> None:
    ap = ardupilot_dialect()
    mav = ap.MAVLink(None, srcSystem=1, srcComponent=1)
    tr = StateTracker("uav1", ORIGIN, lambda b, c: ("GUIDED", True))
    msg = mav.ekf_status_report_encode(GOOD & ~32, 0.1, 0.1, 0.1, 0.1, 0.0)
    tr(ap.MAVLink(None).decode(bytearray(msg.pack(mav))), 1.0)
    s = tr.snapshot()
    assert s.estimator_ok is False and s.estimator.missing == ("EKF_POS_VERT_ABS",)
    assert s.estimator.source == "EKF_STATUS_REPORT" and s.estimator_time == 1.0


def test_ardupilot_is_asked_for_ekf_status_report_not_estimator_status() -> None:
    port = free_block(41)
    with FakeVehicle(port, heartbeat_hz=20.0, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                     dialect=ardupilot_dialect()) as fake:
        drv = VehicleDriver("uav1", f"udpin://127.0.0.1:{port}", "ardupilot", ORIGIN)
        try:
            drv.connect(5.0)
        finally:
            drv.close()
    asked = {int(m.param1) for _, m in fake.commands
             if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert 193 in asked and 230 not in asked  # EKF_STATUS_REPORT, not ESTIMATOR_STATUS
    px4 = VehicleDriver("uav2", f"udpin://127.0.0.1:{free_port()}", "px4", ORIGIN)
    assert 230 in px4.autopilot.telemetry_rates(telemetry_rates(0.05))


# ---- loss detection ----------------------------------------------------------------------------

def test_loss_timeout_follows_the_granted_heartbeat_rate() -> None:
    """PX4 keeps HEARTBEAT at 1 Hz: a message-age criterion with a timeout of 2.5 heartbeat
    intervals; the vehicle is lost only when nothing at all arrives."""
    port = free_block(41)
    with FakeVehicle(port, heartbeat_hz=1.0, position_hz=20.0):
        link = MavLink(f"udpin://127.0.0.1:{port}").open()
        try:
            assert link.wait_heartbeat(5.0)
            ages = []
            deadline = time.monotonic() + 3.3
            while time.monotonic() < deadline:
                h = link.health()
                ages.append((h.heartbeat_age, h.message_age, h.vehicle_lost))
                time.sleep(0.05)
            h = link.health()
        finally:
            link.close()
    assert h.heartbeat_interval == pytest.approx(1.0, abs=0.2)
    assert h.loss_timeout == pytest.approx(2.5, abs=0.5)
    assert max(a for a, _, _ in ages) > 0.8  # the heartbeat is old between beats ...
    assert max(m for _, m, _ in ages) < 0.5  # ... but messages keep coming
    assert not any(lost for _, _, lost in ages)


def test_fast_heartbeats_keep_the_floor_and_silence_is_loss() -> None:
    port = free_block(41)
    link = MavLink(f"udpin://127.0.0.1:{port}", min_loss_timeout=0.6).open()
    try:
        with FakeVehicle(port, heartbeat_hz=20.0):
            assert link.wait_heartbeat(5.0)
            time.sleep(0.5)
            h = link.health()
            assert h.heartbeat_interval == pytest.approx(0.05, abs=0.03)
            assert h.loss_timeout == pytest.approx(0.6) and not h.vehicle_lost
        time.sleep(1.0)
        gone = link.health()
    finally:
        link.close()
    assert gone.vehicle_lost and gone.message_age > 0.6
    assert gone.as_dict()["message_age"] > 0.6 and "last message" in gone.describe()
