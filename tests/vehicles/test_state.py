"""The vehicle state tracker: telemetry -> typed state in the mission ENU frame."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from vehicles.autopilots import PX4
from vehicles.autopilots.px4 import encode_custom_mode
from vehicles.frames import Geodetic, enu_to_geodetic
from vehicles.state import LandedState, StateTracker

ORIGIN = Geodetic(50.0764, 14.4180, 250.0)
MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _msg(m):
    """Give an encoded message its header (as the parser would)."""
    return MAV.decode(bytearray(m.pack(MAV)))


def test_state_in_mission_frame_and_changes() -> None:
    changes = []
    tr = StateTracker("uav2", ORIGIN, PX4().decode_mode, on_change=lambda o, n: changes.append(n))
    home = enu_to_geodetic(ORIGIN, [10.0, -5.0, 0.0])
    tr(_msg(MAV.local_position_ned_encode(0, 1.0, 2.0, -3.0, 0.5, 0.0, -0.1)), 1.0)
    s = tr.snapshot()
    assert s.position is None and s.position_ned is not None  # no origin yet
    tr(_msg(MAV.gps_global_origin_encode(int(home.lat * 1e7), int(home.lon * 1e7),
                                         int(home.alt * 1000))), 1.1)
    s = tr.snapshot()
    # NED (1 north, 2 east, 3 up) from a home at ENU (10, -5, 0)
    assert np.allclose(s.position, [12.0, -4.0, 3.0], atol=0.02)
    assert np.allclose(s.velocity, [0.0, 0.5, 0.1], atol=1e-3)
    assert s.position_valid(1.5) and not s.position_valid(3.0)
    tr(_msg(MAV.attitude_encode(0, 0.1, -0.1, 0.0, 0, 0, 0)), 1.2)  # facing north
    assert math.isclose(tr.snapshot().attitude.yaw, math.pi / 2, abs_tol=1e-3)
    tr(_msg(MAV.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                 mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | 128,
                                 encode_custom_mode(6), 4)), 1.3)
    s = tr.snapshot()
    assert s.mode == "OFFBOARD" and s.offboard and s.armed
    assert changes and changes[-1].mode == "OFFBOARD"
    tr(_msg(MAV.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR)), 1.4)
    tr(_msg(MAV.sys_status_encode(0, 0, 0, 0, 15800, 100, 64, 0, 0, 0, 0, 0, 0)), 1.5)
    s = tr.snapshot()
    assert s.landed == LandedState.IN_AIR and not s.on_ground
    assert s.battery_remaining == 0.64 and s.battery_voltage == 15.8


def test_estimator_flags_invalidate_position() -> None:
    tr = StateTracker("uav1", ORIGIN, PX4().decode_mode)
    tr(_msg(MAV.gps_global_origin_encode(int(ORIGIN.lat * 1e7), int(ORIGIN.lon * 1e7),
                                         int(ORIGIN.alt * 1000))), 0.0)
    tr(_msg(MAV.local_position_ned_encode(0, 0, 0, 0, 0, 0, 0)), 0.0)
    assert tr.snapshot().position_valid(0.1)
    tr(_msg(MAV.estimator_status_encode(0, 8, 0, 0, 0, 0, 0, 0, 0, 0)), 0.05)  # relative only
    assert not tr.snapshot().position_valid(0.1)
    tr(_msg(MAV.estimator_status_encode(0, 16 | 32, 0, 0, 0, 0, 0, 0, 0, 0)), 0.06)
    assert tr.snapshot().position_valid(0.1)
