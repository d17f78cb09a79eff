"""The mock does what the real autopilots do where stock PX4 main and ArduCopter master were
seen to differ from it (each case is listed in sitl_mock/README.md, "Follows the real
autopilots"): PX4's constant-position flag at rest and SYS_STATUS pre-arm bit, ArduPilot's
pre-arm bit, the yaw limits, MAV_SYSID, signing removal, the BRAKE fence breach with manual
recovery and the shove, fresh storage, slip reports and the log format."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from ports import free_block, free_port
from sitl_gcs import PX4_BANK, InProcessSim, M
from test_sitl_fence import ACCEPTED, AP_FENCE, ap_guided_hover, box_items, upload

from sitl_mock.health import EST_CONST_POS, EST_POS_ABS, EST_POS_REL, PREARM, RC
from sitl_mock.signing import now_timestamp

KEY = bytes(range(1, 33))
NAN = float("nan")
# position + yaw + yaw rate (accelerations ignored), velocity + yaw + yaw rate
MASK_P_YAW_RATE = 8 | 16 | 32 | 64 | 128 | 256
MASK_V = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048


def _interval(sim: InProcessSim, name: str, hz: float) -> None:
    msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
    assert sim.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz) == \
        M.MAV_RESULT_ACCEPTED


# ------------------------------------------------------------------ estimator and pre-arm
def test_px4_const_pos_mode_at_rest_with_gnss_and_not_in_the_air():
    """EKF2 ``get_ekf_soln_status``: const_pos_mode includes vehicle_at_rest, with GNSS."""
    sim = InProcessSim("px4")
    sim.run(2.5)
    flags = sim.latest["ESTIMATOR_STATUS"].flags
    assert flags & EST_CONST_POS and flags & EST_POS_REL and flags & EST_POS_ABS
    sim.takeoff_px4(2.5)
    sim.run(2.0)
    flags = sim.latest["ESTIMATOR_STATUS"].flags
    assert not flags & EST_CONST_POS and flags & EST_POS_REL


def test_px4_sys_status_from_the_health_report():
    """SYS_STATUS.hpp: PREARM_CHECK in health only, when arming is possible; an absent
    component that is not missing (RC) is healthy but neither present nor enabled; no
    controller or geofence bits."""
    sim = InProcessSim("px4", ready_delay=2.0)
    sim.run(1.0)
    st = sim.latest["SYS_STATUS"]
    assert not st.onboard_control_sensors_health & PREARM  # no position estimate yet
    sim.run(2.0)
    st = sim.latest["SYS_STATUS"]
    assert st.onboard_control_sensors_health & PREARM
    assert not (st.onboard_control_sensors_present | st.onboard_control_sensors_enabled) \
        & PREARM
    assert st.onboard_control_sensors_health & RC and not st.onboard_control_sensors_present & RC
    assert not st.onboard_control_sensors_present & (M.MAV_SYS_STATUS_GEOFENCE
                                                     | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL)


def test_px4_prearm_bit_clears_with_a_bad_estimate():
    sim = InProcessSim("px4", bad_estimate=True)
    sim.run(2.0)
    st = sim.latest["SYS_STATUS"]
    assert not st.onboard_control_sensors_health & PREARM
    assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    assert st.onboard_control_sensors_enabled & M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL


@pytest.mark.parametrize("bad", [False, True])
def test_ardupilot_prearm_bit(bad):
    """GCS.cpp: PREARM_CHECK present and enabled, healthy while armed or the pre-arm checks
    pass (the mode is not one of them: STABILIZE)."""
    sim = InProcessSim("ardupilot", bad_estimate=bad)
    sim.run(1.5)
    _interval(sim, "SYS_STATUS", 5.0)
    sim.run(1.0)
    st = sim.latest["SYS_STATUS"]
    assert st.onboard_control_sensors_present & PREARM
    assert st.onboard_control_sensors_enabled & PREARM
    assert bool(st.onboard_control_sensors_health & PREARM) is (not bad)


# ------------------------------------------------------------------ yaw
def _yaw_profile_error(sim: InProcessSim, rate_dps: float, seconds: float,
                       make) -> tuple[float, float]:
    """Stream a heading turning at ``rate_dps`` (yaw and yaw rate); (median |yaw rate| flown
    in deg/s, median heading error in deg, both over the last half)."""
    t0 = sim.t
    yaw0 = sim.ap.est.yaw
    r = math.radians(rate_dps)
    sim.stream = lambda: make(yaw0 + r * (sim.t - t0), r)
    rates, errs = [], []
    end = sim.t + seconds
    while sim.t < end:
        sim.run(0.02)
        rates.append(abs(math.degrees(sim.ap.quad.state.yaw_rate)))
        want = yaw0 + r * (sim.t - t0)
        err = (sim.ap.est.yaw - want + math.pi) % (2 * math.pi) - math.pi
        errs.append(abs(math.degrees(err)))
    half = sorted(errs[len(errs) // 2:])
    flown = sorted(rates[len(rates) // 2:])
    return flown[len(flown) // 2], half[len(half) // 2]


def _target(sim: InProcessSim, z: float):
    def make(yaw: float, rate: float):
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        return sim.tx.set_position_target_local_ned_encode(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, MASK_P_YAW_RATE, 0.0, 0.0, z, 0, 0, 0, 0, 0, 0,
            yaw, rate)
    return make


@pytest.mark.parametrize("params, limit", [({}, 60.0), ({"ATC_SLEW_YAW": 18000}, 180.0),
                                           ({"ATC_RATE_Y_MAX": 30}, 30.0)])
def test_ardupilot_guided_yaw_is_slew_limited(params, limit):
    """ArduCopter GUIDED (yaw with rate, ``input_thrust_vector_heading``): the heading turns
    at most ATC_SLEW_YAW (60 deg/s by default) or ATC_RATE_Y_MAX if set; a 90 deg/s plan
    falls behind by more and more unless the slew allows it."""
    sim = InProcessSim("ardupilot", params=params)
    ap_guided_hover(sim, 3.0)
    rate, err = _yaw_profile_error(sim, 90.0, 4.0, _target(sim, -3.0))
    if limit < 90.0:
        assert rate == pytest.approx(limit, rel=0.1)
        assert err > 20.0  # falling behind at (90 - limit) deg/s
    else:
        assert rate == pytest.approx(90.0, rel=0.1) and err < 5.0


def test_px4_offboard_yaw_follows_with_the_rate_feed_forward_and_auto_limits():
    """PX4 main: offboard yawspeed is feed-forward and only MC_YAWRATE_MAX limits it (the
    trajectory setpoint is not heading-smoothed); MPC_YAWRAUTO_MAX 60 / ACC 20 shape the
    automatic modes (a DO_REPOSITION turn)."""
    sim = InProcessSim("px4")
    assert sim.ap.p("MPC_YAWRAUTO_MAX") == 60.0 and sim.ap.p("MPC_YAWRAUTO_ACC") == 20.0
    sim.takeoff_px4(3.0)
    make = _target(sim, -3.0)
    sim.stream = lambda: make(0.0, 0.0)
    sim.run(1.2)
    assert sim.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    rate, err = _yaw_profile_error(sim, 90.0, 4.0, make)
    assert rate == pytest.approx(90.0, rel=0.1) and err < 5.0
    sim.stream = None
    lat, lon, alt = sim.cfg.home
    assert sim.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, 180.0, lat, lon, alt + 3.0) == \
        M.MAV_RESULT_ACCEPTED
    rates = []
    for _ in range(300):
        sim.run(0.02)
        rates.append(abs(math.degrees(sim.ap.quad.state.yaw_rate)))
    assert 20.0 < max(rates[50:]) <= 62.0  # after the offboard turn has died away


# ------------------------------------------------------------------ system ids, signing
def test_ardupilot_master_names_its_system_id_mav_sysid():
    sim = InProcessSim("ardupilot", sysid=7)
    assert sim.ap.p("MAV_SYSID") == 7 and sim.ap.p("MAV_GCS_SYSID") == 255
    assert "SYSID_THISMAV" not in sim.ap.params and "SYSID_MYGCS" not in sim.ap.params
    assert "MAV_SYS_ID" in InProcessSim("px4").ap.params


def test_ardupilot_zero_key_signed_with_the_key_removes_signing_and_it_stays_removed(tmp_path):
    """GCS_Signing.cpp: a SETUP_SIGNING with an all-zero key and timestamp 0, signed with the
    current key, disables signing; storage keeps that across a restart."""
    state = tmp_path / "state.json"
    sim = InProcessSim("ardupilot", heartbeat=False, signing_key=KEY, state_file=state)
    sim.run(0.5)
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key, mav.signing.timestamp = KEY, now_timestamp()
    mav.signing.sign_outgoing = True
    sim.send_raw(mav.setup_signing_encode(1, 1, [0] * 32, 0).pack(mav))
    assert not sim.ap.signing.active
    sim.ap.close()
    again = InProcessSim("ardupilot", heartbeat=False, state_file=state)
    assert not again.ap.signing.active


def test_px4_has_no_setup_signing_handler(tmp_path):
    """PX4 main has no MAVLink signing: SETUP_SIGNING is ignored, the vehicle stays unsigned."""
    sim = InProcessSim("px4", heartbeat=False, state_file=tmp_path / "s.json")
    sim.run(0.5)
    plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
    sim.send_raw(plain.setup_signing_encode(1, 1, list(KEY), now_timestamp()).pack(plain))
    sim.run(0.5)
    assert not sim.ap.signing.active and not (tmp_path / "s.json").exists()
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


# ------------------------------------------------------------------ fence breach, shove
def test_ardupilot_shove_through_the_fence_brakes_and_waits_for_the_ground_station():
    """SIM_SHOVE_X 10 m/s² for 0.6 s through the polygon with FENCE_ACTION 4: "Polygon fence
    breached", "Manual recovery started", BRAKE (7.5 m/s², PSC_JERK_XY), drifting on as the
    shove leaves it; BRAKE stays (no timer) until the GCS changes mode; GUIDED may be entered
    outside, a target outside is refused, one inside is flown and the breach clears."""
    sim = InProcessSim("ardupilot", params={**AP_FENCE, "FENCE_ACTION": 4})
    sim.run(1.0)
    assert upload(sim, box_items(sim, 5.0)) == ACCEPTED
    ap_guided_hover(sim, 3.0)
    sim.stream = lambda: sim.setpoint(3.5, 0.0, -3.0)
    sim.run(6.0)
    sim.send(sim.tx.param_set_encode(1, 1, b"SIM_SHOVE_X", 10.0, M.MAV_PARAM_TYPE_REAL32))
    sim.send(sim.tx.param_set_encode(1, 1, b"SIM_SHOVE_TIME", 600, M.MAV_PARAM_TYPE_INT32))
    assert sim.run(3.0, lambda: sim.mode() == "BRAKE")
    x_breach = sim.pos()[0]
    texts = sim.statustexts
    assert texts.index("Polygon fence breached") < texts.index("Manual recovery started")
    sim.run(30.0)
    assert sim.mode() == "BRAKE" and sim.ap.armed and sim.ap.p("SIM_SHOVE_TIME") == 0
    assert abs(sim.ap.quad.state.vx) < 0.05 and 1.0 < sim.pos()[0] - x_breach < 10.0
    x_stop = sim.pos()[0]
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED  # GUIDED
    sim.stream = lambda: sim.setpoint(x_stop + 5.0, 0.0, -3.0)  # further out: refused
    sim.run(3.0)
    assert sim.pos()[0] == pytest.approx(x_stop, abs=0.3) and sim.ap.setpoints_refused
    sim.stream = lambda: sim.setpoint(0.0, 0.0, -3.0)  # back inside: flown
    assert sim.run(30.0, lambda: math.hypot(*sim.pos()[:2]) < 0.3)
    assert "Fence breach cleared" in sim.statustexts and sim.mode() == "GUIDED"


def test_ardupilot_brake_from_0_9_m_s_stops_within_about_a_metre():
    """ModeBrake: BRAKE_MODE_DECEL_RATE 7.5 m/s² with PSC_JERK_XY 5 m/s³, shaped as
    AC_PosControl ``shape_vel_accel`` (KPa = jerk / accel): real ArduCopter carried on ~1 m
    from 0.9 m/s, the mock ~1.4 m."""
    sim = InProcessSim("ardupilot")
    ap_guided_hover(sim, 3.0)
    sim.stream = lambda: sim.setpoint(vx=0.9, mask=MASK_V)
    sim.run(4.0)
    assert sim.ap.quad.state.vx == pytest.approx(0.9, abs=0.1)
    x0 = sim.pos()[0]
    sim.stream = None
    assert sim.command(M.MAV_CMD_DO_SET_MODE, 1, 17) == M.MAV_RESULT_ACCEPTED
    sim.run(5.0)
    sim.run(5.0)
    assert 0.5 < sim.pos()[0] - x0 < 1.6 and abs(sim.ap.quad.state.vx) < 0.05


def test_shove_fault_pushes_a_px4_vehicle_through_its_fence_into_hold():
    from sitl_mock.faults import FaultSchedule

    faults = FaultSchedule.from_document({"clock": "boot", "events": [
        {"at": 20.0, "kind": "shove", "ned": [15.0, 0.0, 0.0], "duration": 1.0}]})
    sim = InProcessSim("px4", faults=faults)
    sim.run(1.0)
    assert upload(sim, box_items(sim, 3.0)) == ACCEPTED
    sim.takeoff_px4(3.0)
    assert sim.run(20.0, lambda: sim.t >= 20.5) and sim.ap.quad.state.vx > 2.0
    assert sim.run(3.0, lambda: sim.mode() == "HOLD" and sim.ap.failsafe == "geofence breach")


# ------------------------------------------------------------------ process: state, slip, log
def _mock(tmp_path: Path, base: int, *args: str,
          key: Path | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "sitl_mock", "--base-port", str(base), "--duration", "0.3",
           "--ready-delay", "0.1", *args]
    if key is not None:
        cmd += ["--signing-key", str(key)]
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)


def _said(r: subprocess.CompletedProcess) -> list[str]:
    """The mock's stderr lines less its slip reports (``SIM_SLIP``: this machine's load)."""
    from sitl_mock.runner import SLIP_PREFIX

    return [ln for ln in r.stderr.splitlines() if SLIP_PREFIX not in ln]


def test_fresh_storage_unless_kept_and_a_stored_key_is_named_in_one_line(tmp_path):
    key = tmp_path / "k.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    # the same instance (its state file is named by port) each time
    base = free_block(2, PX4_BANK)
    r = _mock(tmp_path, base, "--keep-state", key=key)
    assert r.returncode == 0 and "signing=" in r.stdout
    r = _mock(tmp_path, base)  # fresh storage: the key given before is not remembered
    assert r.returncode == 0 and "signing=" not in r.stdout
    assert _said(r) == [], r.stderr  # nothing on stderr but what the machine's load causes
    r = _mock(tmp_path, base, "--keep-state")  # kept: it comes up signed, and says so
    assert "signing=" in r.stdout
    lines = [ln for ln in r.stderr.splitlines() if "stored key" in ln]
    assert len(lines) == 1 and lines[0].startswith("sitl_mock: sys 1 comes up signed")
    assert "delete" in lines[0] and "--keep-state" in lines[0]


def test_a_slipping_vehicle_says_so_machine_readably(monkeypatch):
    """The runner cannot keep up (here: a clock that runs away): SIM_SLIP as STATUSTEXT,
    NAMED_VALUE_FLOAT and on stderr."""
    import socket

    from sitl_mock import runner as R
    from sitl_mock.config import AutopilotConfig

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.0)
    port = free_port()
    r = R.Runner(R.RunnerConfig(AutopilotConfig(ready_delay=0.1, state_file=None), port,
                                gcs.getsockname()[1], speedup=1.0, duration=1.0))
    clock = [100.0]

    def fake() -> float:
        clock[0] += 0.05  # 50 ms of wall time per call: far more than 5 steps of 4 ms
        return clock[0]

    monkeypatch.setattr(R.time, "monotonic", fake)
    assert r.run() == 0
    assert r.slipped_sim > 0.5
    parser = M.MAVLink(None)
    texts, values = [], []
    while True:
        try:
            data = gcs.recv(65536)
        except BlockingIOError:
            break
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            elif m.get_type() == "NAMED_VALUE_FLOAT":
                values.append((m.name, m.value))
    gcs.close()
    assert any(t.startswith("SIM_SLIP speedup 1 behind ") for t in texts), texts
    assert values and all(n == "SIM_SLIP" and v > 0 for n, v in values)


def _executor_sitl_first_line(tmp_path: Path, base: int, *args: str) -> str:
    import signal

    env = {**os.environ, "TMPDIR": str(tmp_path)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "executor", "sitl", "--count", "1", "--base-port", str(base),
         "--ready-delay", "0.2", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=env)
    line = ""
    try:
        line = proc.stdout.readline()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate(timeout=10)
            raise AssertionError(f"executor sitl {' '.join(args)} did not stop within 60 s of "
                                 f"SIGTERM (first line {line!r}); its stderr:\n{err}") from None
        proc.stdout.close()
        proc.stderr.close()
    return line


def test_executor_sitl_starts_fresh_unless_asked_to_keep_state(tmp_path):
    key = tmp_path / "k.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    base = free_block(2, PX4_BANK)
    assert "signed" in _executor_sitl_first_line(tmp_path, base, "--keep-state",
                                                 "--signing-key", str(key))
    assert "signed" not in _executor_sitl_first_line(tmp_path, base)
    assert "signed" in _executor_sitl_first_line(tmp_path, base, "--keep-state")


def test_a_forged_frame_with_a_future_timestamp_does_not_lock_out_the_ground_station(tmp_path):
    """Signatures are checked by pymavlink, which records a stream's timestamp before it
    checks the signature; the vehicle undoes that for a refused frame (the MAVLink C library
    checks the signature first), so a forgery stamped ten minutes ahead does not make the real
    ground station's next frames look replayed."""
    sim = InProcessSim("ardupilot", heartbeat=False, signing_key=KEY,
                       state_file=tmp_path / "s.json")
    sim.run(1.5)

    def signer(key: bytes, ahead: float = 0.0) -> M.MAVLink:
        mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        mav.signing.secret_key, mav.signing.link_id = key, 0
        mav.signing.timestamp = now_timestamp() + int(ahead * 100_000)
        mav.signing.sign_outgoing = True
        return mav

    def arm(mav: M.MAVLink) -> bytes:
        return mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                       0, 0).pack(mav)

    sim.send_raw(arm(signer(bytes(range(101, 133)), ahead=600.0)))
    assert not sim.ap.armed and sim.ap.signing.counters.refused_bad_signature == 1
    sim.send_raw(sim.tx.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0,
                                            0).pack(signer(KEY)))
    sim.send_raw(arm(signer(KEY)))
    assert sim.ap.armed and sim.ap.signing.counters.refused_replay == 0
