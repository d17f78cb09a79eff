"""Parameters that bound flight (issue 10 §3): the parameter protocol of each flavour, their
real defaults, units and encodings, and the controllers obeying them."""

from __future__ import annotations

import math
import struct
import subprocess
import sys

import pytest
from sitl_gcs import InProcessSim, M

from sitl_mock.params import ParamError, ParamTable, ardupilot_specs, px4_specs

PX4_LIMITS = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
              "MPC_ACC_HOR_MAX": 5.0, "MPC_ACC_UP_MAX": 4.0, "MPC_ACC_DOWN_MAX": 3.0,
              "MPC_JERK_AUTO": 4.0, "COM_OF_LOSS_T": 1.0, "MPC_XY_P": 0.95,
              "MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4, "MPC_XY_VEL_D_ACC": 0.2,
              "MPC_Z_P": 1.0, "MPC_Z_VEL_P_ACC": 4.0, "MPC_Z_VEL_I_ACC": 2.0}
AP_LIMITS = {"WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
             "WPNAV_ACCEL": 250.0, "WPNAV_ACCEL_Z": 100.0, "GUID_TIMEOUT": 3.0}


def read(sim: InProcessSim, name: str | None = None, index: int = -1):
    n = len(sim.history["PARAM_VALUE"])
    sim.send(sim.tx.param_request_read_encode(1, 1, (name or "").encode(), index))
    got = sim.history["PARAM_VALUE"][n:]
    assert len(got) == 1, (name, index)
    return got[0][1]


def test_px4_limits_read_by_name_with_px4_defaults():
    sim = InProcessSim()
    sim.run(0.5)
    for name, default in PX4_LIMITS.items():
        pv = read(sim, name)
        assert pv.param_id == name and pv.param_type == M.MAV_PARAM_TYPE_REAL32
        assert pv.param_value == pytest.approx(default)
    # INT32 parameters are sent byte-wise (the capability bit says so)
    pv = read(sim, "COM_OBL_RC_ACT")
    assert pv.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 0
    assert sim.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    caps = sim.latest["AUTOPILOT_VERSION"].capabilities
    assert caps & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not caps & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE


def test_ardupilot_limits_in_centimetres_c_cast():
    sim = InProcessSim("ardupilot")
    sim.run(0.5)
    for name, default in AP_LIMITS.items():
        pv = read(sim, name)
        assert pv.param_type == M.MAV_PARAM_TYPE_REAL32
        assert pv.param_value == pytest.approx(default)
    pv = read(sim, "FENCE_ENABLE")
    assert pv.param_type == M.MAV_PARAM_TYPE_INT8 and pv.param_value == 0.0  # C cast
    pv = read(sim, "RTL_ALT")
    assert pv.param_type == M.MAV_PARAM_TYPE_INT32 and pv.param_value == 1500.0
    assert sim.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    caps = sim.latest["AUTOPILOT_VERSION"].capabilities
    assert caps & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_read_by_index_and_list(autopilot):
    sim = InProcessSim(autopilot)
    sim.run(0.5)
    first = read(sim, index=0)
    assert first.param_index == 0 and first.param_count > 40
    n = len(sim.history["PARAM_VALUE"])
    sim.send(sim.tx.param_request_list_encode(1, 1))
    listed = [m for _, m in sim.history["PARAM_VALUE"][n:]]
    assert len(listed) == first.param_count
    assert [m.param_index for m in listed] == list(range(first.param_count))
    by_index = read(sim, index=7)
    assert by_index.param_id == listed[7].param_id
    # unknown names and indices are not answered (as PX4 and ArduPilot)
    n = len(sim.history["PARAM_VALUE"])
    sim.send(sim.tx.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    sim.send(sim.tx.param_request_read_encode(1, 1, b"", 10_000))
    assert len(sim.history["PARAM_VALUE"]) == n


def test_px4_param_set_lowers_the_descent_limit_live():
    sim = InProcessSim(params={"MPC_Z_VEL_MAX_DN": 3.0})
    sim.takeoff_px4(alt=12.0)
    sim.offboard_px4(0.0, 0.0, -12.0)
    sim.run(5.0)
    n = len(sim.history["PARAM_VALUE"])
    sim.send(sim.tx.param_set_encode(1, 1, b"MPC_Z_VEL_MAX_DN", 1.0, M.MAV_PARAM_TYPE_REAL32))
    ack = sim.history["PARAM_VALUE"][n:]
    assert ack and ack[-1][1].param_id == "MPC_Z_VEL_MAX_DN" and ack[-1][1].param_value == 1.0
    # a position setpoint 10 m below: PX4 clips the velocity setpoint to MPC_Z_VEL_MAX_DN
    sim.stream = lambda: sim.setpoint(0, 0, -2.0)
    speeds = []
    sim.run(8.0, lambda: speeds.append(sim.ap.quad.state.vz) and False)
    assert max(speeds) <= 1.0 + 0.05
    assert max(speeds) > 0.9


def test_px4_offboard_velocity_setpoint_is_clipped_to_mpc_xy_vel_max():
    sim = InProcessSim(params={"MPC_XY_VEL_MAX": 2.0})
    sim.takeoff_px4(alt=5.0)
    sim.stream = lambda: sim.setpoint(vx=8.0, vy=0.0, vz=0.0, mask=1 | 2 | 4 | 64 | 128 | 256
                                      | 2048)
    sim.run(1.2)
    assert sim.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    sim.run(20.0)
    assert sim.ap.ctrl.vel_sp[0] == pytest.approx(2.0)
    assert sim.ap.quad.state.vx == pytest.approx(2.0, abs=0.1)


def test_ardupilot_guided_shapes_acceleration_to_wpnav_accel():
    """A 'relaxed' trajectory asking 5 m/s^2 is flown within WPNAV_ACCEL (2.5 m/s^2)."""
    sim = InProcessSim("ardupilot")
    sim.run(1.2)
    for name in ("LOCAL_POSITION_NED",):
        sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"), 20_000)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == M.MAV_RESULT_ACCEPTED
    assert sim.run(20, lambda: not sim.ap.guided_takeoff)
    sim.run(3.0)
    t0 = sim.t

    def plan(t):  # 5 m/s^2 for 1 s, then 5 m/s cruise
        u = max(0.0, min(t - t0, 1.0))
        x = 2.5 * u * u + 5.0 * max(0.0, t - t0 - 1.0)
        v = 5.0 * u
        a = 5.0 if t - t0 < 1.0 else 0.0
        return sim.setpoint(x, 0, -5, vx=v, ax=a, mask=2048)

    sim.stream = lambda: plan(sim.t)
    acc = []
    sim.run(4.0, lambda: acc.append(sim.ap.ac.xy.ax) and False)
    assert max(acc) == pytest.approx(2.5, abs=0.05)  # the shaped (desired) acceleration
    assert max(abs(a) for a in acc) <= 2.5 + 1e-6
    # a lower WPNAV_ACCEL (cm/s^2) lowers it at once
    sim.send(sim.tx.param_set_encode(1, 1, b"WPNAV_ACCEL", 100.0, M.MAV_PARAM_TYPE_REAL32))
    assert sim.ap.ac.limits[1] == pytest.approx(1.0)


def test_param_table_encodings_round_trip():
    for bytewise, specs in ((True, px4_specs(3)), (False, ardupilot_specs(3))):
        table = ParamTable(specs, bytewise)
        for name in table.names:
            wire, _ = table.encode(name)
            assert table.decode(name, wire) == table[name], name
    table = ParamTable(px4_specs(1), True)
    with pytest.raises(ParamError, match="unknown"):
        table.set("WPNAV_SPEED", 1.0)
    with pytest.raises(ParamError, match="integer"):
        table.set("COM_OBL_RC_ACT", 1.5)
    with pytest.raises(ParamError, match="finite"):
        table.set("MPC_XY_P", math.nan)


def test_param_option_at_start_and_bad_param_is_one_line(base_port):
    base = base_port(1)
    r = subprocess.run([sys.executable, "-m", "sitl_mock", "--base-port", str(base),
                        "--param", "WPNAV_SPEED=500"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "WPNAV_SPEED" in r.stderr
    r = subprocess.run([sys.executable, "-m", "sitl_mock", "--base-port", str(base),
                        "--param", "MPC_XY_P=fast"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "MPC_XY_P" in r.stderr


def test_param_set_nan_is_refused_and_the_value_reported():
    sim = InProcessSim("ardupilot")
    sim.run(0.5)
    n = len(sim.history["PARAM_VALUE"])
    sim.send(sim.tx.param_set_encode(1, 1, b"WPNAV_ACCEL", math.nan, M.MAV_PARAM_TYPE_REAL32))
    pv = sim.history["PARAM_VALUE"][n:][-1][1]
    assert pv.param_id == "WPNAV_ACCEL" and pv.param_value == 250.0  # unchanged
