"""The parameter protocol: both value encodings, retries, confirmation of PARAM_SET, the
encoding chosen from AUTOPILOT_VERSION, and each flavour's limits in SI."""

from __future__ import annotations

import math
import struct

import pytest
from fake_vehicle import FakeVehicle, Param, ardupilot_dialect
from ports import free_block

from vehicles.driver import VehicleDriver
from vehicles.frames import Geodetic
from vehicles.limits import VehicleLimits
from vehicles.link import MavLink, mavlink
from vehicles.params import (
    BYTEWISE,
    C_CAST,
    CAP_BYTEWISE,
    CAP_C_CAST,
    ParamClient,
    ParamError,
    decode_value,
    encode_value,
    encoding_from_capabilities,
)

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
F, I32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32

PX4_DEFAULTS = {"MPC_XY_VEL_MAX": Param(F, 12.0), "MPC_Z_VEL_MAX_UP": Param(F, 3.0),
                "MPC_Z_VEL_MAX_DN": Param(F, 1.5), "MPC_ACC_HOR_MAX": Param(F, 5.0),
                "MPC_ACC_UP_MAX": Param(F, 4.0), "MPC_ACC_DOWN_MAX": Param(F, 3.0),
                "COM_OF_LOSS_T": Param(F, 1.0), "GF_ACTION": Param(I32, 1, 0, 5),
                "GF_MAX_VER_DIST": Param(F, 0.0, 0, 10000),
                "MC_YAWRATE_MAX": Param(F, 200.0), "MPC_YAWRAUTO_MAX": Param(F, 60.0)}
AP_DEFAULTS = {"WPNAV_SPEED": Param(F, 1000.0), "WPNAV_SPEED_UP": Param(F, 250.0),
               "WPNAV_SPEED_DN": Param(F, 150.0), "WPNAV_ACCEL": Param(F, 250.0),
               "WPNAV_ACCEL_Z": Param(F, 100.0), "GUID_TIMEOUT": Param(F, 3.0),
               "FENCE_ENABLE": Param(mavlink.MAV_PARAM_TYPE_INT8, 0, 0, 1),
               "FENCE_TYPE": Param(mavlink.MAV_PARAM_TYPE_INT8, 7, 0, 15),
               "FENCE_ACTION": Param(mavlink.MAV_PARAM_TYPE_INT8, 1, 0, 5),
               "FENCE_ALT_MAX": Param(F, 100.0, 10, 1000),
               "ATC_RATE_Y_MAX": Param(F, 0.0), "ATC_ACCEL_Y_MAX": Param(F, 27000.0),
               "ATC_SLEW_YAW": Param(F, 6000.0)}


def _copy(params: dict[str, Param]) -> dict[str, Param]:
    return {k: Param(p.ptype, p.value, p.lo, p.hi) for k, p in params.items()}


@pytest.mark.parametrize("ptype", [mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8,
                                   mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                                   I32, mavlink.MAV_PARAM_TYPE_UINT32])
@pytest.mark.parametrize("encoding", [BYTEWISE, C_CAST])
def test_integer_encodings_round_trip(ptype: int, encoding: str) -> None:
    for value in (0, 1, 5, 100, 127):
        wire = encode_value(value, ptype, encoding)
        # through a float32 on the wire, as pymavlink packs and unpacks it
        wire = struct.unpack("<f", struct.pack("<f", wire))[0]
        assert decode_value(wire, ptype, encoding) == value


def test_bytewise_is_not_a_cast() -> None:
    assert encode_value(1, I32, BYTEWISE) == struct.unpack("<f", struct.pack("<i", 1))[0]
    assert 0 < encode_value(1, I32, BYTEWISE) < 1e-40  # 1.4e-45, a denormal
    assert encode_value(1, I32, C_CAST) == 1.0
    assert decode_value(2.0, I32, C_CAST) == 2
    assert decode_value(2.5, F, BYTEWISE) == 2.5
    with pytest.raises(ParamError):
        encode_value(300, mavlink.MAV_PARAM_TYPE_INT8, C_CAST)


def test_encoding_from_capabilities() -> None:
    assert encoding_from_capabilities(CAP_BYTEWISE | 4, C_CAST) == BYTEWISE
    assert encoding_from_capabilities(CAP_C_CAST, BYTEWISE) == C_CAST
    assert encoding_from_capabilities(0, C_CAST) == C_CAST
    assert encoding_from_capabilities(None, BYTEWISE) == BYTEWISE


def test_px4_limits_bytewise_from_autopilot_version() -> None:
    port = free_block(41)
    with FakeVehicle(port, params=_copy(PX4_DEFAULTS), encoding="bytewise",
                     capabilities=CAP_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
        drv = VehicleDriver("uav1", f"udpin://127.0.0.1:{port}", "px4", ORIGIN)
        try:
            drv.connect(5.0)
            assert drv.param_encoding(timeout=3.0) == BYTEWISE
            limits = drv.read_limits()
            assert drv.read_params(["GF_ACTION"]) == {"GF_ACTION": 1}
            assert drv.set_param("GF_ACTION", 2) == 2
            assert drv.read_params(["GF_ACTION"])["GF_ACTION"] == 2
        finally:
            drv.close()
    assert isinstance(limits, VehicleLimits)
    assert (limits.horizontal_speed, limits.up_speed, limits.down_speed) == (12, 3, 1.5)
    assert (limits.horizontal_accel, limits.up_accel,
            limits.down_accel, limits.offboard_timeout) == (5, 4, 3, 1)
    assert limits.source_of("down_speed") == "MPC_Z_VEL_MAX_DN"
    assert limits.describe("down_speed") == "MPC_Z_VEL_MAX_DN = 1.5 (1.50 m/s)"
    # offboard headings are bounded by the rate controller; the auto modes' slew is shown
    assert limits.yaw_rate == pytest.approx(math.radians(200.0)) and limits.yaw_accel is None
    assert limits.auto_yaw_rate == pytest.approx(math.radians(60.0))
    assert limits.describe("yaw_rate") == "MC_YAWRATE_MAX = 200 (200.00 °/s)"


def test_ardupilot_limits_c_cast_in_centimetres() -> None:
    port = free_block(41)
    with FakeVehicle(port, params=_copy(AP_DEFAULTS), encoding="c_cast",
                     autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, dialect=ardupilot_dialect(),
                     capabilities=CAP_C_CAST):
        drv = VehicleDriver("uav1", f"udpin://127.0.0.1:{port}", "ardupilot", ORIGIN)
        try:
            drv.connect(5.0)
            limits = drv.read_limits()
            assert drv.set_param("FENCE_ACTION", 4) == 4
        finally:
            drv.close()
    assert limits.horizontal_speed == pytest.approx(10.0)
    assert limits.up_speed == pytest.approx(2.5) and limits.down_speed == pytest.approx(1.5)
    assert limits.horizontal_accel == pytest.approx(2.5)
    assert limits.up_accel == limits.down_accel == pytest.approx(1.0)
    assert limits.offboard_timeout == 3.0 and limits.describe("up_speed").startswith(
        "WPNAV_SPEED_UP = 250")
    # ATC_RATE_Y_MAX 0 is "no limit", so GUIDED's heading rate is ATC_SLEW_YAW's;
    # ATC_ACCEL_Y_MAX and ATC_SLEW_YAW are in cdeg/s(²)
    assert limits.yaw_rate == pytest.approx(math.radians(60.0))
    assert limits.describe("yaw_rate") == "ATC_SLEW_YAW = 6000 (60.00 °/s)"
    assert limits.yaw_accel == pytest.approx(math.radians(270.0))
    assert limits.auto_yaw_rate == pytest.approx(math.radians(60.0))


def test_without_autopilot_version_the_flavour_decides() -> None:
    port = free_block(41)
    with FakeVehicle(port, params=_copy(AP_DEFAULTS), encoding="c_cast",
                     autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, dialect=ardupilot_dialect()):
        drv = VehicleDriver("uav1", f"udpin://127.0.0.1:{port}", "ardupilot", ORIGIN)
        try:
            drv.connect(5.0)
            assert drv.param_encoding(timeout=0.3) == C_CAST
            assert drv.set_param("FENCE_ENABLE", 1) == 1
        finally:
            drv.close()


def test_lost_answers_are_requested_again() -> None:
    port = free_block(41)
    with FakeVehicle(port, params=_copy(PX4_DEFAULTS), param_drop=4) as fake:
        link = MavLink(f"udpin://127.0.0.1:{port}").open()
        try:
            assert link.wait_heartbeat(5.0)
            client = ParamClient(link, "uav1", BYTEWISE)
            got = client.read(["MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_DN"], timeout=0.3, retries=4)
        finally:
            link.close()
    assert got == {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_DN": 1.5}
    requests = [m for m in fake.received if m.get_type() == "PARAM_REQUEST_READ"]
    assert len(requests) >= 5


def test_unknown_parameter_and_refused_value_are_named() -> None:
    port = free_block(41)
    with FakeVehicle(port, params=_copy(PX4_DEFAULTS)):
        link = MavLink(f"udpin://127.0.0.1:{port}").open()
        try:
            assert link.wait_heartbeat(5.0)
            client = ParamClient(link, "uav3", BYTEWISE)
            with pytest.raises(ParamError, match="uav3: no PARAM_VALUE for NOPE_PARAM after 2"):
                client.read(["MPC_XY_VEL_MAX", "NOPE_PARAM"], timeout=0.2, retries=2)
            with pytest.raises(ParamError, match="GF_ACTION: set 9, the vehicle keeps 1"):
                client.set("GF_ACTION", 9, timeout=0.3, retries=2)
            with pytest.raises(ParamError, match="not a finite"):
                client.set("GF_MAX_VER_DIST", math.nan)
            with pytest.raises(ParamError, match="parameter name"):
                client.read(["A_NAME_LONGER_THAN_16"])
        finally:
            link.close()


def test_limits_must_be_positive() -> None:
    from vehicles.autopilots import PX4

    params = {k: p.value for k, p in PX4_DEFAULTS.items()}
    params["MPC_Z_VEL_MAX_DN"] = 0.0
    with pytest.raises(ValueError, match="MPC_Z_VEL_MAX_DN = 0.0 does not give a positive"):
        PX4().limits_from_parameters(params)
