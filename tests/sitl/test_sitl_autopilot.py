"""The mock autopilot's behaviour in simulated time (real MAVLink packing, no sockets)."""

from __future__ import annotations

import math
import struct

import pytest
from sitl_gcs import TYPE_MASK_POS, TYPE_MASK_VEL, InProcessSim, M

from sitl_mock.faults import FaultEvent, FaultSchedule
from sitl_mock.geo import MapProjection

NAN = float("nan")
HOME = (47.397742, 8.545594, 488.0)
ACCEPTED, TEMP_REJ, DENIED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED, \
    M.MAV_RESULT_DENIED
UNSUPPORTED, FAILED = M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_FAILED
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_OFFBOARD = 6 << 16


def rate(sim: InProcessSim, name: str, t0: float, t1: float) -> float:
    n = sum(1 for t, _ in sim.history[name] if t0 <= t < t1)
    return n / (t1 - t0)


# --------------------------------------------------------------------------- wire basics
def test_px4_heartbeat_and_boot():
    sim = InProcessSim(ready_delay=2.0)
    sim.run(1.5)
    hb = sim.latest["HEARTBEAT"]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == PX4_HOLD and hb.system_status == M.MAV_STATE_STANDBY
    assert rate(sim, "HEARTBEAT", 0.0, 1.5) == pytest.approx(2 / 1.5)
    # no position estimate yet: no local position, GPS unhealthy, arming refused
    assert "LOCAL_POSITION_NED" not in sim.latest and "HOME_POSITION" not in sim.latest
    ss = sim.latest["SYS_STATUS"]
    assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
    assert sim.latest["GPS_RAW_INT"].fix_type < 3
    assert sim.command(ARM, 1) == TEMP_REJ
    sim.run(1.0)
    ss = sim.latest["SYS_STATUS"]
    assert ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
    assert ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    home = sim.latest["HOME_POSITION"]
    origin = sim.latest["GPS_GLOBAL_ORIGIN"]
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)
    assert (origin.latitude, origin.longitude, origin.altitude) == (473977420, 85455940, 488000)
    lp = sim.latest["LOCAL_POSITION_NED"]
    assert (lp.x, lp.y, lp.z) == (0.0, 0.0, 0.0)
    assert lp.time_boot_ms == pytest.approx(sim.t * 1000, abs=40)
    assert rate(sim, "LOCAL_POSITION_NED", 2.1, sim.t) == pytest.approx(30, rel=0.1)
    assert sim.latest["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert sim.command(ARM, 1) == ACCEPTED
    sim.run(1.1)
    hb = sim.latest["HEARTBEAT"]
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE


def test_commands_unsupported_foreign_and_malformed():
    sim = InProcessSim()
    sim.run(1.2)
    assert sim.command(M.MAV_CMD_DO_DIGICAM_CONTROL) == UNSUPPORTED
    n = len(sim.history["COMMAND_ACK"])
    sim.send(sim.tx.command_long_encode(7, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))  # sysid 7
    sim.send(sim.tx.command_long_encode(1, 100, ARM, 0, 1, 0, 0, 0, 0, 0, 0))  # camera comp
    assert len(sim.history["COMMAND_ACK"]) == n and not sim.ap.armed
    # garbage, a truncated frame and a frame with a bad CRC around a good command
    good = sim.tx.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(sim.tx)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    sim.send_raw(b"\x00\xfe\x13garbage\xfd\x09")
    sim.send_raw(bytes(bad_crc))
    sim.send_raw(good[:7])  # truncated: must not swallow the next datagram
    sim.send_raw(b"\x13\x37" + good)
    acks = sim.history["COMMAND_ACK"][n:]
    assert len(acks) == 1 and acks[0][1].result == ACCEPTED and sim.ap.armed
    ack = acks[0][1]
    assert ack.target_system == 255 and ack.target_component == 190
    # an unknown message id is ignored
    unknown = bytearray(good)
    unknown[7:10] = b"\x39\x30\x00"
    sim.send_raw(bytes(unknown))
    sim.run(0.1)


def test_message_interval_request_message_timesync_params():
    sim = InProcessSim()
    sim.run(1.2)
    t0 = sim.t
    assert sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                       20_000) == ACCEPTED
    assert sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == ACCEPTED
    sim.run(2.0)
    assert rate(sim, "LOCAL_POSITION_NED", t0 + 0.1, sim.t) == pytest.approx(50, rel=0.05)
    assert rate(sim, "ATTITUDE", t0 + 0.1, sim.t) == 0
    assert sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == UNSUPPORTED
    assert sim.command(M.MAV_CMD_GET_MESSAGE_INTERVAL,
                       M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == ACCEPTED
    assert sim.latest["MESSAGE_INTERVAL"].interval_us == 20_000
    for msg_id, name in ((M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
                         (M.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
                         (M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN")):
        n = len(sim.history[name])
        assert sim.command(M.MAV_CMD_REQUEST_MESSAGE, msg_id) == ACCEPTED
        assert len(sim.history[name]) == n + 1
    av = sim.latest["AUTOPILOT_VERSION"]
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert sim.command(M.MAV_CMD_REQUEST_MESSAGE, 12345) == UNSUPPORTED
    sim.send(sim.tx.timesync_encode(0, 123456789))
    ts = sim.latest["TIMESYNC"]
    assert ts.ts1 == 123456789 and ts.tc1 == pytest.approx(sim.t * 1e9, rel=1e-6)
    # parameters (PX4 INT32 bytewise encoding) and their effect
    sim.send(sim.tx.param_request_read_encode(1, 1, b"COM_DL_LOSS_T", -1))
    pv = sim.latest["PARAM_VALUE"]
    assert pv.param_id == "COM_DL_LOSS_T" and pv.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 10
    sim.send(sim.tx.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 4.0, M.MAV_PARAM_TYPE_REAL32))
    assert sim.latest["PARAM_VALUE"].param_value == 4.0
    assert sim.command(ARM, 1) == ACCEPTED
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == ACCEPTED
    assert sim.run(20, lambda: sim.ap.mode == "HOLD" and not sim.ap.landed)
    assert sim.pos()[2] == pytest.approx(-4.0, abs=0.2)


# --------------------------------------------------------------------------- PX4 flight
def test_px4_takeoff_landed_states_and_land():
    sim = InProcessSim()
    sim.run(1.1)
    assert sim.command(ARM, 1) == ACCEPTED
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, HOME[2] + 3.0) \
        == ACCEPTED
    assert sim.latest["HEARTBEAT"].custom_mode in (PX4_HOLD, (4 << 16) | (2 << 24))
    states = []
    sim.run(8.0, lambda: states.append(sim.ap.landed_state()) and False)
    assert states[0] == M.MAV_LANDED_STATE_ON_GROUND or states[0] == M.MAV_LANDED_STATE_TAKEOFF
    assert M.MAV_LANDED_STATE_TAKEOFF in states and states[-1] == M.MAV_LANDED_STATE_IN_AIR
    assert sim.mode() == "HOLD" and sim.pos()[2] == pytest.approx(-3.0, abs=0.15)
    gp = sim.latest["GLOBAL_POSITION_INT"]
    assert gp.relative_alt == pytest.approx(3000, abs=150) and gp.alt == pytest.approx(491000,
                                                                                      abs=150)
    # disarm in the air is refused unless forced
    assert sim.command(ARM, 0) == TEMP_REJ and sim.ap.armed
    assert sim.command(M.MAV_CMD_NAV_LAND) == ACCEPTED
    assert sim.run(2.0) and sim.ap.landed_state() == M.MAV_LANDED_STATE_LANDING
    assert sim.run(15, lambda: sim.ap.landed)
    assert sim.latest["EXTENDED_SYS_STATE"].landed_state in (M.MAV_LANDED_STATE_LANDING,
                                                             M.MAV_LANDED_STATE_ON_GROUND)
    t_landed = sim.t
    assert sim.run(5, lambda: not sim.ap.armed)  # COM_DISARM_LAND = 2 s
    assert sim.t - t_landed == pytest.approx(2.0, abs=0.05)
    assert any("Disarmed" in s for s in sim.statustexts)


def test_px4_preflight_auto_disarm():
    sim = InProcessSim()
    sim.run(1.1)
    assert sim.command(ARM, 1) == ACCEPTED
    t0 = sim.t
    assert sim.run(15, lambda: not sim.ap.armed)
    assert sim.t - t0 == pytest.approx(10.0, abs=0.05)  # COM_DISARM_PRFLT


def test_px4_offboard_needs_a_setpoint_stream():
    sim = InProcessSim()
    sim.takeoff_px4()
    assert sim.set_mode_px4(6) == TEMP_REJ  # no setpoints at all
    sim.stream, sim.stream_hz = (lambda: sim.setpoint(0, 0, -2.5)), 1.5
    sim.run(3.0)
    assert sim.set_mode_px4(6) == TEMP_REJ  # a stream, but below 2 Hz
    sim.stream = None
    sim.run(1.0)
    sim.stream, sim.stream_hz, sim._next_sp = (lambda: sim.setpoint(0, 0, -2.5)), 10.0, sim.t
    sim.run(0.6)
    assert sim.set_mode_px4(6) == TEMP_REJ  # above 2 Hz, but not for 1 s yet
    sim.run(0.6)
    assert sim.set_mode_px4(6) == ACCEPTED
    sim.run(1.1)
    assert sim.latest["HEARTBEAT"].custom_mode == PX4_OFFBOARD
    # setpoints for another system are not ours, other frames are rejected: neither keeps
    # offboard alive (PX4 falls back to COM_OBL_RC_ACT = 0, Position)
    sim.stream = lambda: sim.setpoint(0, 0, -2.5, target=2)
    assert sim.run(3, lambda: sim.mode() == "POSCTL")
    sim.stream = lambda: sim.setpoint(0, 0, -2.5)
    sim.run(1.2)
    assert sim.set_mode_px4(6) == ACCEPTED
    sim.stream = lambda: sim.setpoint(5, 0, -2.5, frame=M.MAV_FRAME_BODY_NED)
    assert sim.run(3, lambda: sim.mode() == "POSCTL")
    assert abs(sim.pos()[0]) < 0.2


def test_px4_offboard_tracks_and_loss_falls_back_to_position_and_descends():
    """Real PX4 (COM_OBL_RC_ACT 0): after COM_OF_LOSS_T (+ ~0.3 s of commander latency) the
    fallback is Position mode; without RC it descends slowly, lands and disarms."""
    sim = InProcessSim()
    sim.takeoff_px4()
    sim.offboard_px4(3.0, -2.0, -6.0)
    sim.run(15.0)
    assert sim.pos() == pytest.approx((3.0, -2.0, -6.0), abs=0.05)
    tgt = sim.latest["POSITION_TARGET_LOCAL_NED"]
    assert (tgt.x, tgt.y, tgt.z) == (3.0, -2.0, -6.0)
    assert tgt.type_mask == TYPE_MASK_POS
    sim.stream = None
    t_last = sim.ap.sp_last
    assert sim.run(3, lambda: sim.mode() != "OFFBOARD")
    assert sim.mode() == "POSCTL"
    assert sim.t - t_last == pytest.approx(1.3, abs=0.05)  # COM_OF_LOSS_T 1.0 + latency
    sim.run(1.05)
    assert sim.latest["HEARTBEAT"].custom_mode == 3 << 16
    assert any(s == "Failsafe activated" for s in sim.statustexts)
    z0 = sim.pos()[2]
    sim.run(2.0)
    assert sim.pos()[2] > z0 + 0.8  # descending at MPC_LAND_SPEED (0.7 m/s)
    assert sim.pos()[:2] == pytest.approx((3.0, -2.0), abs=0.3)  # held in place
    assert sim.run(30, lambda: not sim.ap.armed)
    assert sim.pos()[2] == 0.0


@pytest.mark.parametrize("action, mode", [("hold", "HOLD"), ("land", "LAND"), ("rtl", "RTL")])
def test_px4_offboard_loss_action_is_configurable(action, mode):
    sim = InProcessSim(offboard_loss_action=action)
    assert sim.ap.p("COM_OBL_RC_ACT") == {"hold": 5, "land": 4, "rtl": 3}[action]
    sim.takeoff_px4()
    sim.offboard_px4(0.0, 0.0, -3.0)
    sim.run(3.0)
    sim.stream = None
    assert sim.run(3, lambda: sim.mode() != "OFFBOARD")
    assert sim.mode() == mode
    if mode == "HOLD":
        sim.run(15)
        assert sim.mode() == "HOLD" and not sim.ap.landed


def test_px4_velocity_acceleration_yaw_setpoints():
    sim = InProcessSim()
    sim.takeoff_px4()
    sim.stream = lambda: sim.setpoint(vx=1.0, vy=0.5, vz=0.0, yaw=1.0, mask=TYPE_MASK_VEL)
    sim.run(1.2)
    assert sim.set_mode_px4(6) == ACCEPTED
    sim.run(20.0)  # against SIH's drag the velocity integrator needs a while (tau 4.5 s)
    lp = sim.latest["LOCAL_POSITION_NED"]
    assert (lp.vx, lp.vy) == pytest.approx((1.0, 0.5), abs=0.05)
    assert sim.latest["ATTITUDE"].yaw == pytest.approx(1.0, abs=0.02)
    tgt = sim.latest["POSITION_TARGET_LOCAL_NED"]
    assert tgt.type_mask & 0b111 == 0b111 and tgt.vx == 1.0


def test_px4_global_setpoint():
    sim = InProcessSim()
    sim.takeoff_px4()
    proj = MapProjection(*HOME)
    lat, lon = proj.reproject(4.0, 3.0)
    mask = 0b0000_1101_1111_1000

    def sp():
        return sim.tx.set_position_target_global_int_encode(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, int(round(lat * 1e7)),
            int(round(lon * 1e7)), 5.0, 0, 0, 0, 0, 0, 0, 0, 0)

    sim.stream = sp
    sim.run(1.2)
    assert sim.set_mode_px4(6) == ACCEPTED
    sim.run(20)
    assert sim.pos() == pytest.approx((4.0, 3.0, -5.0), abs=0.05)


def test_px4_gcs_heartbeat_loss_is_off_by_default():
    sim = InProcessSim()
    assert sim.ap.p("NAV_DLL_ACT") == 0  # PX4's default: disabled
    sim.takeoff_px4()
    sim.heartbeat = False
    sim.run(20)
    assert sim.mode() == "HOLD" and not sim.ap.landed


def test_px4_gcs_heartbeat_loss_holds_then_returns_home_and_lands():
    sim = InProcessSim(params={"NAV_DLL_ACT": 2, "RTL_RETURN_ALT": 15.0})
    sim.takeoff_px4()
    sim.offboard_px4(12.0, 5.0, -4.0)
    sim.run(15)
    sim.heartbeat = False
    t_last = sim.ap.gcs_last_heartbeat
    # the GCS heartbeat stops, so does the offboard stream in this test: keep it alive
    assert sim.run(12, lambda: sim.mode() == "HOLD")
    assert sim.t - t_last == pytest.approx(10.0, abs=0.05)  # COM_DL_LOSS_T
    assert any("entering Hold for 5 seconds" in s for s in sim.statustexts)
    t_hold = sim.t
    assert sim.run(7, lambda: sim.mode() == "RTL")
    assert sim.t - t_hold == pytest.approx(5.0, abs=0.05)  # COM_FAIL_ACT_T
    sim.run(1.05)
    assert sim.latest["HEARTBEAT"].custom_mode == (4 << 16) | (5 << 24)
    assert sim.run(20, lambda: sim.pos()[2] < -14.5)  # climbs to RTL_RETURN_ALT
    assert sim.run(90, lambda: not sim.ap.armed)
    assert sim.pos() == pytest.approx((0.0, 0.0, 0.0), abs=0.3)


def test_px4_low_battery_rtl():
    sim = InProcessSim(battery_percent=8.0, params={"COM_LOW_BAT_ACT": 3})
    sim.takeoff_px4()
    sim.offboard_px4(5.0, 0.0, -3.0)
    assert sim.run(120, lambda: sim.mode() == "RTL")
    assert sim.ap.battery <= 0.07 + 1e-6  # BAT_CRIT_THR
    assert any("battery" in s.lower() for s in sim.statustexts)
    sim.run(1.05)
    bs = sim.latest["BATTERY_STATUS"]
    assert bs.charge_state == M.MAV_BATTERY_CHARGE_STATE_LOW and bs.battery_remaining <= 8
    assert bs.current_battery > 1000  # > 10 A while flying


def test_battery_drains_with_thrust():
    sim = InProcessSim()
    sim.run(20)
    idle = 1.0 - sim.ap.battery
    sim2 = InProcessSim()
    sim2.takeoff_px4()
    t0, b0 = sim2.t, sim2.ap.battery
    sim2.run(20)
    flying = b0 - sim2.ap.battery
    assert flying > 10 * idle * (20 / (sim2.t - t0))


def test_disturbances_push_and_gust_move_the_vehicle_and_it_recovers():
    faults = FaultSchedule([
        FaultEvent(14.0, "push", vector_ned=(2.0, 0.0, 0.0)),
        FaultEvent(26.0, "gust", bearing_deg=90.0, magnitude=8.0, duration=3.0),
    ])
    sim = InProcessSim(faults=faults)
    sim.takeoff_px4()
    sim.offboard_px4(0.0, 0.0, -5.0)
    t_arm = sim.ap.ever_armed_at
    sim.run(t_arm + 14.0 - sim.t - 0.01)
    x0 = sim.pos()[0]
    assert abs(x0) < 0.05
    sim.run(0.02)
    assert sim.pos()[0] == pytest.approx(x0 + 2.0, abs=0.02)  # pushed north
    sim.run(11.0)
    assert abs(sim.pos()[0]) < 0.1  # back
    dev = []
    sim.run(t_arm + 32.0 - sim.t, lambda: dev.append(sim.pos()[1]) and False)
    assert max(dev) > 0.3  # the gust blew it east
    sim.run(11.0)
    assert abs(sim.pos()[1]) < 0.1


def test_crash_goes_silent():
    sim = InProcessSim(faults=FaultSchedule([FaultEvent(12.0, "crash")]))
    sim.takeoff_px4()
    sim.run(sim.ap.ever_armed_at + 12.1 - sim.t)
    n = sum(len(v) for v in sim.history.values())
    sim.run(3.0)
    assert sum(len(v) for v in sim.history.values()) == n
    assert sim.pos()[2] == 0.0  # fell


def test_command_int_and_set_mode_message():
    sim = InProcessSim()
    sim.run(1.1)
    assert sim.command(ARM, 1, use_int=True) == ACCEPTED
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 0, 0, 4.0, use_int=True,
                       frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) == ACCEPTED
    assert sim.run(20, lambda: sim.mode() == "HOLD" and not sim.ap.landed)
    assert sim.pos()[2] == pytest.approx(-4.0, abs=0.2)
    sim.send(sim.tx.set_mode_encode(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                    (4 << 16) | (5 << 24)))
    assert sim.mode() == "RTL" and sim.latest["COMMAND_ACK"].result == ACCEPTED
    assert sim.set_mode_px4(3) == TEMP_REJ  # POSCTL needs RC
    assert sim.set_mode_px4(9, 0) == DENIED  # no such mode


# --------------------------------------------------------------------------- ArduPilot
def ap_stream_all(sim: InProcessSim) -> None:
    for name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE"):
        mid = getattr(M, f"MAVLINK_MSG_ID_{name}")
        assert sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 100_000) == ACCEPTED


def test_ardupilot_streams_only_when_asked_and_mode_numbers():
    sim = InProcessSim("ardupilot")
    sim.run(3.0)
    assert set(sim.history) == {"HEARTBEAT", "STATUSTEXT"}
    hb = sim.latest["HEARTBEAT"]
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0  # STABILIZE
    ap_stream_all(sim)
    sim.run(1.0)
    assert rate(sim, "LOCAL_POSITION_NED", sim.t - 0.9, sim.t) == pytest.approx(10, rel=0.15)
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == ACCEPTED
    sim.run(1.1)
    assert sim.latest["HEARTBEAT"].custom_mode == 4
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 99) == FAILED


def test_ardupilot_guided_takeoff_setpoints_and_guid_timeout():
    sim = InProcessSim("ardupilot")
    sim.run(1.2)
    ap_stream_all(sim)
    # takeoff needs armed + GUIDED
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == FAILED
    assert sim.command(ARM, 1) == ACCEPTED  # STABILIZE is armable
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == FAILED
    # position targets outside GUIDED are ignored
    sim.send(sim.setpoint(3, 0, -5))
    assert sim.ap.ext_sp is None
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == ACCEPTED
    # in GUIDED on the ground a target alone does not take off
    sim.stream = lambda: sim.setpoint(3, 0, -5)
    sim.run(2.0)
    assert sim.ap.landed and sim.pos()[2] == 0.0
    sim.stream = None
    assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == ACCEPTED
    assert sim.run(15, lambda: not sim.ap.guided_takeoff)
    assert sim.pos()[2] == pytest.approx(-5.0, abs=0.2)
    assert sim.latest["HEARTBEAT"].custom_mode == 4
    sim.send(sim.setpoint(4, 1, -5))
    sim.run(10)
    assert sim.pos() == pytest.approx((4.0, 1.0, -5.0), abs=0.05)
    # a velocity target stops after GUID_TIMEOUT = 3 s without updates
    sim.send(sim.setpoint(vx=1.0, vy=0.0, vz=0.0, mask=TYPE_MASK_VEL))
    sim.run(2.5)
    assert sim.latest["LOCAL_POSITION_NED"].vx == pytest.approx(1.0, abs=0.1)
    sim.run(6.0)
    assert abs(sim.latest["LOCAL_POSITION_NED"].vx) < 0.05
    x_stop = sim.pos()[0]
    sim.run(3.0)
    assert sim.pos()[0] == pytest.approx(x_stop, abs=0.1)
    assert sim.command(M.MAV_CMD_NAV_LAND) == ACCEPTED
    sim.run(1.1)
    assert sim.latest["HEARTBEAT"].custom_mode == 9
    assert sim.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    sim.run(1.1)
    assert sim.latest["HEARTBEAT"].custom_mode == 6
    assert sim.run(60, lambda: not sim.ap.armed)
    assert sim.pos() == pytest.approx((0.0, 0.0, 0.0), abs=0.3)


def test_ardupilot_arming_refused_without_estimate():
    sim = InProcessSim("ardupilot", ready_delay=3.0)
    sim.run(0.5)
    assert sim.command(ARM, 1) == FAILED
    assert sim.command(ARM, 1, 21196) == ACCEPTED  # forced
    assert math.isfinite(sim.t)


def test_whole_vehicle_is_deterministic_for_a_seed():
    def flight(seed: int):
        faults = FaultSchedule([
            FaultEvent(0.0, "wind", "boot", vector_ned=(1.0, 2.0, 0.0), turbulence=1.5),
            FaultEvent(4.0, "gust", bearing_deg=200.0, magnitude=5.0, duration=2.0),
        ])
        sim = InProcessSim(faults=faults, seed=seed)
        sim.takeoff_px4()
        sim.offboard_px4(2.0, 1.0, -3.0)
        sim.run(10.0)
        return sim.pos(), sim.latest["LOCAL_POSITION_NED"].time_boot_ms

    a, b, c = flight(7), flight(7), flight(8)
    assert a == b
    assert a[0] != c[0]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_do_reposition_flies_to_the_geodetic_target(autopilot):
    """MAV_CMD_DO_REPOSITION (COMMAND_INT, degE7, relative altitude): PX4 holds there (Hold),
    ArduPilot flies there in GUIDED; a NaN altitude keeps the current one (COMMAND_LONG)."""
    sim = InProcessSim(autopilot)
    if autopilot == "px4":
        sim.takeoff_px4(3.0)
    else:
        sim.run(1.2)
        ap_stream_all(sim)
        assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == ACCEPTED
        assert sim.command(ARM, 1) == ACCEPTED
        assert sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == ACCEPTED
        assert sim.run(15, lambda: not sim.ap.guided_takeoff)
    lat, lon = sim.ap.proj.reproject(4.0, -2.0)[:2]  # 4 m north, 2 m west of the origin
    assert sim.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat * 1e7, lon * 1e7, 5.0,
                       use_int=True, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) == ACCEPTED
    assert sim.mode() == ("HOLD" if autopilot == "px4" else "GUIDED")
    sim.run(12)
    x, y, z = sim.pos()
    assert (x, y, z) == (pytest.approx(4.0, abs=0.3), pytest.approx(-2.0, abs=0.3),
                         pytest.approx(-5.0, abs=0.3))
    assert sim.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    sim.run(3)
    assert sim.pos()[2] == pytest.approx(-5.0, abs=0.3)
