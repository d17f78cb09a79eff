"""Heading on the wire: a mission-frame (ENU) yaw and yaw rate, through the vehicle's frame and
the driver's encoder, as SET_POSITION_TARGET_LOCAL_NED carries them — ψ_ned = π/2 − ψ_enu,
ψ̇_ned = −ψ̇_enu, type_mask 0 (yaw and yaw rate both used: PX4 takes the rate as the attitude
controller's feed-forward, ArduCopter GUIDED as AutoYaw ANGLE_RATE) — and back through
ATTITUDE."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from vehicles.autopilots import PX4
from vehicles.driver import VehicleDriver
from vehicles.frames import Geodetic, LocalFrame, enu_to_geodetic
from vehicles.state import StateTracker

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
DECODER = mavlink.MAVLink(None)


@pytest.mark.parametrize(("yaw_enu", "rate_enu", "yaw_ned", "rate_ned"), [
    (0.0, 0.5, math.pi / 2, -0.5),                 # facing east, turning left (CCW)
    (math.pi / 2, -0.3, 0.0, 0.3),                 # facing north, turning right
    (math.pi, 0.0, -math.pi / 2, 0.0),             # facing west
    (-3.1, 1.0, -math.pi / 2 - 0.0415927, -1.0),   # near ±π: wrapped, not 4.67 rad
])
def test_yaw_and_rate_on_the_wire(yaw_enu: float, rate_enu: float, yaw_ned: float,
                                  rate_ned: float) -> None:
    frame = LocalFrame.between(ORIGIN, enu_to_geodetic(ORIGIN, (3.0, -2.0, 0.0)))
    row = np.array([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_enu, rate_enu]])
    ned = frame.rows_to_vehicle(row)[0]
    drv = VehicleDriver("uav1", "udpin://127.0.0.1:0", "px4", ORIGIN, sysid=1)
    drv.link.open()
    try:
        msg = DECODER.decode(bytearray(drv.encode_setpoint(10, ned)))
    finally:
        drv.close()
    assert msg.type_mask == 0 and msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    wrapped = math.remainder(msg.yaw - yaw_ned, 2 * math.pi)
    assert wrapped == pytest.approx(0.0, abs=1e-5) and -math.pi <= msg.yaw <= math.pi
    assert msg.yaw_rate == pytest.approx(rate_ned, abs=1e-6)
    # the vehicle's ATTITUDE (NED yaw) comes back as the mission's ENU heading
    tracker = StateTracker("uav1", ORIGIN, PX4().decode_mode)
    tracker.frame = frame
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tracker(DECODER.decode(bytearray(mav.attitude_encode(0, 0.0, 0.0, msg.yaw, 0, 0,
                                                         msg.yaw_rate).pack(mav))), 0.0)
    back = tracker.snapshot().attitude.yaw
    assert math.remainder(back - yaw_enu, 2 * math.pi) == pytest.approx(0.0, abs=1e-5)
