"""Conformance on the wire: real UDP on loopback, one process per vehicle, pymavlink client."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest
from ports import free_block
from sitl_gcs import PX4_BANK, Gcs, M, px4_mode

from sitl_mock.geo import MapProjection

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
NAN = float("nan")


@pytest.fixture
def gcs_list():
    made: list[Gcs] = []
    yield made
    for g in made:
        g.close()


def connect(fleet, gcs_list, index=0, **kw) -> Gcs:
    g = Gcs(fleet.gcs_port(fleet.specs[index]), **kw)
    gcs_list.append(g)
    g.wait_connected(30)
    return g


def _talk(port: int, *msgs, seconds: float = 2.0, sysid: int = 250) -> set[str]:
    """Send ``msgs`` (built by a function of a MAVLink packer) from a fresh socket to the
    vehicle's port; the message types that come back within ``seconds``."""
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(0.2)
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    parser = M.MAVLink(None)
    got: set[str] = set()
    try:
        for make in msgs:
            other.sendto(make(mav).pack(mav), ("127.0.0.1", port))
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, addr = other.recvfrom(65536)
            except TimeoutError:
                continue
            assert addr == ("127.0.0.1", port)
            got |= {m.get_type() for m in parser.parse_buffer(data) or []}
    finally:
        other.close()
    return got


def _request_version(mav):
    return mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                   M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)


def test_ports_and_sysids(fleet_factory, gcs_list):
    fleet = fleet_factory(2)
    base = fleet.base_port
    assert fleet.urls == [f"udpin://127.0.0.1:{base}", f"udpin://127.0.0.1:{base + 1}"]
    for i in range(2):
        g = connect(fleet, gcs_list, i)
        hb = g.heartbeat()
        assert hb.get_srcSystem() == i + 1 and hb.get_srcComponent() == 1
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4


def test_an_unpinned_vehicle_replies_to_whoever_talks(fleet_factory, gcs_list):
    fleet = fleet_factory(1)
    # vehicle 0 listens on base+40; nobody has sent a heartbeat yet: it answers the sender
    got = _talk(fleet.base_port + 40, _request_version)
    assert {"COMMAND_ACK", "AUTOPILOT_VERSION", "HEARTBEAT"} <= got


def test_a_pinned_vehicle_ignores_other_addresses(fleet_factory, gcs_list):
    """Issue 11 §2: once a ground station's heartbeat pinned the vehicle, another address gets
    no answer, no telemetry, and its commands (even a forced arm) are not obeyed."""
    fleet = fleet_factory(1, ready_delay=0.5)
    g = connect(fleet, gcs_list)  # sends GCS heartbeats: pins the vehicle to its port
    g.wait_msg("LOCAL_POSITION_NED", 30)

    def force_arm(mav):
        return mav.command_long_encode(1, 1, ARM, 0, 1, 21196, 0, 0, 0, 0, 0)

    def heartbeat(mav):
        return mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    got = _talk(fleet.base_port + 40, heartbeat, force_arm, _request_version, seconds=1.5)
    assert got == set()
    time.sleep(0.5)
    hb = g.heartbeat()
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert g.count("COMMAND_ACK") == 0
    # the pinned ground station is still served
    assert g.command(1, M.MAV_CMD_REQUEST_MESSAGE,
                     M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED


def test_a_new_ground_station_takes_over_after_silence(fleet_factory, gcs_list):
    fleet = fleet_factory(1, speedup=4.0, extra_args=("--pin-timeout", "2"))
    g = connect(fleet, gcs_list)
    g.close()  # the pinned station goes silent; 2 s sim = 0.5 s wall at x4 (unloaded)

    def heartbeat(mav):
        return mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    # the pin expires after 2 s of simulated time, however slowly that passes on this machine:
    # a new station keeps asking until it is answered (the pin itself: the test above)
    deadline = time.monotonic() + 30
    got: set[str] = set()
    while not {"COMMAND_ACK", "AUTOPILOT_VERSION", "HEARTBEAT"} <= got:
        assert time.monotonic() < deadline, f"no take-over in 30 s wall, heard {got}"
        got = _talk(fleet.base_port + 40, heartbeat, _request_version, seconds=1.5)


def test_each_vehicle_has_its_own_home_and_origin(fleet_factory, gcs_list):
    fleet = fleet_factory(2)
    origins = []
    for i in range(2):
        g = connect(fleet, gcs_list, i)
        o = g.wait_msg("GPS_GLOBAL_ORIGIN", 30)
        h = g.wait_msg("HOME_POSITION", 30)
        lp = g.wait_msg("LOCAL_POSITION_NED", 30)
        assert (lp.x, lp.y, lp.z) == (0.0, 0.0, 0.0)  # each at its own local origin
        assert (o.latitude, o.longitude) == (h.latitude, h.longitude)
        origins.append((o.latitude * 1e-7, o.longitude * 1e-7, o.altitude * 1e-3))
    north, east = MapProjection(*origins[0]).project(*origins[1][:2])
    assert north == pytest.approx(0.0, abs=0.02) and east == pytest.approx(5.0, abs=0.02)


def _lpn_stamps(g: Gcs, since_ms: int) -> list[int]:
    """time_boot_ms of every LOCAL_POSITION_NED heard stamped at or after ``since_ms``."""
    with g.lock:
        return [m.time_boot_ms for _, m in g.history["LOCAL_POSITION_NED"]
                if m.time_boot_ms >= since_ms]


def _wait_sim(g: Gcs, since_ms: int, sim_s: float, what: str) -> list[int]:
    """Wait (wall time-out generous for a loaded machine) until the vehicle's telemetry is
    stamped ``sim_s`` simulated seconds after ``since_ms``; the stamps heard in that span."""
    end = since_ms + int(sim_s * 1000)
    g.wait(lambda: g.local_position().time_boot_ms >= end, 30 + 2 * sim_s, what)
    return [t for t in _lpn_stamps(g, since_ms) if t <= end]


def test_speedup_scales_time_and_telemetry(fleet_factory, gcs_list):
    """At x4 the vehicle's clock runs on and its telemetry keeps its rate in simulated time:
    LOCAL_POSITION_NED at 30 Hz of time_boot_ms, stamps strictly increasing. The sim/wall
    ratio and the rate per wall second depend on this machine's load: bench/sitl_bench.py
    ``--wire-only`` prints them."""
    fleet = fleet_factory(1, speedup=4.0)
    g = connect(fleet, gcs_list)
    first = g.wait_msg("LOCAL_POSITION_NED", 30)
    stamps = _wait_sim(g, first.time_boot_ms, 8.0, "8 s of simulated time")
    assert stamps == sorted(set(stamps))
    span = (stamps[-1] - stamps[0]) / 1000.0
    assert span >= 7.9
    assert (len(stamps) - 1) / span == pytest.approx(30.0, rel=0.1)


def test_fly_offboard_over_udp_and_setpoint_log(fleet_factory, gcs_list, tmp_path):
    fleet = fleet_factory(1, speedup=4.0, setpoint_log_dir=tmp_path)
    g = connect(fleet, gcs_list)
    g.wait_msg("LOCAL_POSITION_NED", 30)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(1, M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == 0
    g.wait(lambda: px4_mode(g.heartbeat()) == (4, 3) and g.local_position().z < -2.3, 40,
           "takeoff into Hold")
    assert g.set_mode_px4(1, 6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    g.stream_hz = 40.0  # 10 Hz of simulated time at x4
    g.stream = lambda: g.position_setpoint(1, 2.0, 1.0, -4.0)
    _wait_sim(g, g.local_position().time_boot_ms, 2.0, "2 s of setpoints")
    assert g.set_mode_px4(1, 6, timeout=15) == M.MAV_RESULT_ACCEPTED
    g.wait(lambda: abs(g.local_position().x - 2.0) < 0.05 and abs(g.local_position().z + 4) <
           0.05, 30, "reach the setpoint")
    g.stream = None
    # PX4's offboard-loss fallback (COM_OBL_RC_ACT 0): Position mode
    g.wait(lambda: px4_mode(g.heartbeat()) == (3, 0), 30, "offboard loss -> Position")
    fleet.stop()
    lines = (tmp_path / "setpoints_sys1.log").read_text().splitlines()
    assert lines[0].startswith("#")
    rows = [tuple(float(v) for v in ln.split()) for ln in lines[1:]]
    assert len(rows) > 40
    assert all(r[2] == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED and r[3] == 1
               for r in rows)
    walls = [r[0] for r in rows]
    sims = [r[1] for r in rows]
    # both receive stamps in order (their periods, 1/40 s wall and x4 in simulated time,
    # depend on the machine's load: bench/sitl_bench.py --wire-only prints them)
    assert walls == sorted(walls) and sims == sorted(sims)
    assert sims[-1] > sims[0] and walls[-1] > walls[0]


def test_downlink_packet_loss(fleet_factory, gcs_list):
    """50 % downlink loss: half of the 30 Hz LOCAL_POSITION_NED arrives, counted against
    simulated time (the stamps), so a slow machine does not change the figure."""
    fleet = fleet_factory(1, speedup=4.0, extra_args=("--packet-loss", "50,down"))
    g = connect(fleet, gcs_list)
    first = g.wait_msg("LOCAL_POSITION_NED", 30)
    stamps = _wait_sim(g, first.time_boot_ms, 16.0, "16 s of simulated time")
    sent = 30.0 * (stamps[-1] - stamps[0]) / 1000.0 + 1  # sent at 30 Hz over the span
    assert len(stamps) / sent == pytest.approx(0.5, rel=0.25)


def test_uplink_loss_cut_and_crash(fleet_factory, gcs_list, tmp_path):
    faults = tmp_path / "faults.yaml"
    faults.write_text(textwrap.dedent("""
        clock: boot
        events:
          - {at: 4, kind: link_cut, duration: 4}
          - {at: 12, kind: crash}
    """))
    fleet = fleet_factory(1, speedup=4.0, faults=faults,
                          extra_args=("--packet-loss", "100,up"))
    g = connect(fleet, gcs_list)
    # uplink fully lost: the vehicle talks but never hears us
    g.send(g.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
    time.sleep(0.3)
    assert g.count("COMMAND_ACK") == 0
    # link cut from 4 s to 8 s of simulated time: a gap in time_boot_ms of ~4 s
    g.wait(lambda: g.local_position() is not None and g.local_position().time_boot_ms > 9000,
           40, "link back")
    stamps = [m.time_boot_ms for _, m in g.history["LOCAL_POSITION_NED"]]
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    assert max(gaps) == pytest.approx(4000, abs=150)
    # crash at 12 s (simulated): silence, while the process is still alive. Heard last: a
    # stamp within two periods of 12 s (none later than one period after it); then nothing
    # at all, not even a heartbeat
    g.wait(lambda: g.local_position().time_boot_ms >= 12000 - 67, 40, "the last stamps")
    assert g.local_position().time_boot_ms <= 12000 + 34
    time.sleep(1.0)
    n = sum(len(v) for v in g.history.values())
    time.sleep(1.0)
    assert sum(len(v) for v in g.history.values()) == n
    assert g.local_position().time_boot_ms <= 12000 + 34
    assert fleet.alive() == [True]


def test_latency(fleet_factory, gcs_list):
    """400 ms of one-way latency, in simulated time, both ways: when a command leaves, the
    newest telemetry heard is stamped at least 400 ms before the vehicle's clock; the command
    reaches the vehicle 400 ms later, and telemetry stamped then comes back with the ack.
    So the stamps heard before the command and with its ack are >= 800 ms apart, less one
    telemetry period (33 ms), however loaded the machine (the wall round trip, 200 ms at x4
    unloaded: bench/sitl_bench.py --wire-only)."""
    fleet = fleet_factory(1, speedup=4.0, extra_args=("--latency", "400"))
    g = connect(fleet, gcs_list)
    g.wait_msg("LOCAL_POSITION_NED", 30)
    before = g.local_position().time_boot_ms
    assert g.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                     timeout=15) == M.MAV_RESULT_ACCEPTED
    assert g.local_position().time_boot_ms - before >= 800 - 34


def test_ardupilot_flavour_on_the_wire(fleet_factory, gcs_list):
    fleet = fleet_factory(1, autopilot="ardupilot")
    g = connect(fleet, gcs_list)
    assert g.heartbeat().autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    time.sleep(0.6)
    assert g.count("LOCAL_POSITION_NED") == 0 and g.count("ATTITUDE") == 0
    assert g.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                     50_000) == M.MAV_RESULT_ACCEPTED
    g.wait_msg("LOCAL_POSITION_NED", 30)


def test_sigterm_and_parent_death_stop_vehicles(tmp_path):
    base = free_block(2, PX4_BANK)
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import os, sys
        from sitl_mock.launcher import MockFleet, VehicleSpec, default_home
        f = MockFleet([VehicleSpec(i, i + 1, default_home(i)) for i in range(2)],
                      base_port={base}).start()
        print(" ".join(str(p.pid) for p in f.procs), flush=True)
        os._exit(0)  # dies without stopping its fleet
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120)
    pids = [int(p) for p in out.stdout.split()]
    assert len(pids) == 2

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True

    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.05)
    assert not any(alive(p) for p in pids)
    # SIGTERM: clean, prompt exit with status 0
    proc = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--base-port", str(base)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("READY sysid=1 url=udpin://127.0.0.1:")
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 0
    proc.stdout.close()


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("- {at: 1, kind: packet_loss, percent: 300}\n")
    base = str(free_block(2, PX4_BANK))  # refused before anything binds, yet a free one
    for args in (["--faults", str(bad)], ["--home", "91,0,0"], ["--rate", "FOO=3"]):
        r = subprocess.run([sys.executable, "-m", "sitl_mock", "--base-port", base, *args],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and r.stdout == ""
    r = subprocess.run([sys.executable, "-m", "sitl_mock", "--base-port", base, "--faults",
                        str(bad)],
                       capture_output=True, text=True, timeout=120)
    assert str(bad) in r.stderr and "percent" in r.stderr


def test_launcher_reports_a_vehicle_that_cannot_start():
    from sitl_mock.launcher import MockFleet, VehicleSpec, default_home

    base = free_block(2, PX4_BANK)
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", base + 41))  # vehicle 1's port is taken
    try:
        fleet = MockFleet([VehicleSpec(i, i + 1, default_home(i)) for i in range(2)],
                          base_port=base)
        with pytest.raises(RuntimeError, match="sysid 2 exited with code 1"):
            fleet.start()
        assert fleet.procs == []  # the one that did start was stopped again
    finally:
        blocker.close()
    with pytest.raises(ValueError, match="duplicate"):
        MockFleet([VehicleSpec(0, 1, default_home(0)), VehicleSpec(1, 1, default_home(1))])
