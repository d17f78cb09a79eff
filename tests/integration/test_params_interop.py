"""Parameters across the boundary: the ground station's ParamClient/VehicleDriver against the
mock's parameter protocol, PX4 (byte-wise INT32, SI units) and ArduPilot (C-cast, cm)."""

from __future__ import annotations

import pytest
from interop import connect, fleet, specs

from vehicles.params import ParamError


def test_px4_limits_are_its_defaults_and_follow_lowered_parameters():
    lowered = {"MPC_XY_VEL_MAX": 4.0, "MPC_Z_VEL_MAX_DN": 0.8, "MPC_ACC_HOR_MAX": 2.0}
    vs = specs(2, "px4")
    vs[1] = type(vs[1])(**{**vs[1].__dict__, "params": lowered})
    with fleet(vs) as f:
        default = connect(f.urls[0], "px4", vehicle_id="uav1")
        low = connect(f.urls[1], "px4", vehicle_id="uav2")
        try:
            a, b = default.read_limits(), low.read_limits()
        finally:
            default.close()
            low.close()
    # PX4 mc_pos_control defaults (m/s, m/s², s)
    assert (a.horizontal_speed, a.up_speed, a.down_speed) == (12.0, 3.0, 1.5)
    assert (a.horizontal_accel, a.up_accel, a.down_accel) == (5.0, 4.0, 3.0)
    assert a.offboard_timeout == 1.0 and a.autopilot == "px4"
    assert (b.horizontal_speed, b.down_speed, b.horizontal_accel) == (4.0, 0.8, 2.0)
    assert b.up_speed == 3.0
    assert b.describe("down_speed") == "MPC_Z_VEL_MAX_DN = 0.8 (0.80 m/s)"


def test_ardupilot_limits_are_converted_from_centimetres():
    lowered = {"WPNAV_SPEED": 300.0, "WPNAV_SPEED_DN": 60.0, "WPNAV_ACCEL_Z": 80.0}
    vs = specs(2, "ardupilot")
    vs[1] = type(vs[1])(**{**vs[1].__dict__, "params": lowered})
    with fleet(vs) as f:
        default = connect(f.urls[0], "ardupilot", vehicle_id="uav1")
        low = connect(f.urls[1], "ardupilot", vehicle_id="uav2")
        try:
            a, b = default.read_limits(), low.read_limits()
        finally:
            default.close()
            low.close()
    # AC_WPNav defaults: 1000 / 250 / 150 cm/s, 250 / 100 cm/s², GUID_TIMEOUT 3 s
    assert (a.horizontal_speed, a.up_speed, a.down_speed) == (10.0, 2.5, 1.5)
    assert (a.horizontal_accel, a.up_accel, a.down_accel) == (2.5, 1.0, 1.0)
    assert a.offboard_timeout == 3.0
    assert (b.horizontal_speed, b.down_speed) == (3.0, 0.6)
    assert b.up_accel == b.down_accel == 0.8
    assert b.parameters["WPNAV_SPEED"] == 300.0
    assert b.describe("horizontal_speed") == "WPNAV_SPEED = 300 (3.00 m/s)"


@pytest.mark.parametrize("autopilot, real, integer", [
    ("px4", "MPC_XY_VEL_MAX", "GF_ACTION"),          # REAL32 / INT32 sent byte-wise
    ("ardupilot", "WPNAV_SPEED", "FENCE_ACTION"),    # REAL32 / INT8 C-cast
])
def test_set_param_round_trip(autopilot, real, integer):
    with fleet(specs(1, autopilot)) as f:
        drv = connect(f.urls[0], autopilot)
        try:
            assert drv.set_param(real, 7.25) == pytest.approx(7.25)
            assert drv.read_params([real])[real] == pytest.approx(7.25)
            assert drv.set_param(integer, 3) == 3
            got = drv.read_params([integer])[integer]
            assert got == 3 and isinstance(got, int)
            with pytest.raises(ParamError, match="NOPE_PARAM"):
                drv.read_params(["NOPE_PARAM"], timeout=0.5, retries=2)
            with pytest.raises(ParamError, match="no PARAM_VALUE confirming NOPE_PARAM"):
                drv.params.set("NOPE_PARAM", 1.0, param_type=9, timeout=0.5, retries=2)
        finally:
            drv.close()
