"""Start anywhere, any port (issue 12): homes in the southern hemisphere, inputs checked once
before anything starts, ``executor sitl --base-port`` / ``--mission`` (YAML or plan.mcap,
UDP and TCP vehicle URLs)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from ports import free_block, free_port
from sitl_gcs import PX4_BANK, Gcs, M

from sitl_mock.geo import MapProjection
from sitl_mock.launcher import FleetConfigError, MockFleet, VehicleSpec

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "wind_turbine.yaml"
SOUTH = (-35.363262, 149.165237, 584.0)  # ArduPilot's SITL home (Canberra)


def test_mocks_start_in_the_southern_hemisphere(fleet_factory):
    base = free_block(2, PX4_BANK)
    specs = [VehicleSpec(i, i + 1, (SOUTH[0], SOUTH[1] + 1e-4 * i, SOUTH[2]),
                         autopilot="ardupilot" if i else "px4") for i in range(2)]
    fleet = MockFleet(specs, speedup=2.0, ready_delay=0.5, base_port=base)
    with fleet:
        for i, spec in enumerate(specs):
            g = Gcs(fleet.gcs_port(spec))
            try:
                g.wait_connected(30)
                g.command(i + 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HOME_POSITION,
                          200_000)
                home = g.wait_msg("HOME_POSITION", 30)
                assert home.latitude == round(spec.home[0] * 1e7)
                assert home.longitude == round(spec.home[1] * 1e7)
            finally:
                g.close()


@pytest.mark.parametrize("speedup", [math.inf, 1e308, 0.0, -2.0, math.nan, 5000.0])
def test_a_bad_speedup_is_refused_before_anything_starts(speedup):
    fleet = MockFleet([VehicleSpec(0, 1, SOUTH)], speedup=speedup,
                      base_port=free_block(2, PX4_BANK))
    with pytest.raises(FleetConfigError, match="--speedup") as exc:
        fleet.start()
    assert "\n" not in str(exc.value) and fleet.procs == []


def test_a_bad_faults_file_is_reported_once(tmp_path):
    bad = tmp_path / "f.yaml"
    bad.write_text("- {at: 1, kind: packet_loss, percent: 300}\n")
    specs = [VehicleSpec(i, i + 1, SOUTH, faults=bad) for i in range(3)]
    base = free_block(2, PX4_BANK)  # refused before anything binds, yet a free one
    fleet = MockFleet(specs, base_port=base)
    with pytest.raises(FleetConfigError) as exc:
        fleet.start()
    msg = str(exc.value)
    assert msg.startswith(str(bad)) and "percent" in msg and "\n" not in msg
    assert fleet.procs == []
    # unknown parameter, bad key file, clashing ports: all one line, nothing started
    gcs = free_port()
    for fleet, needle in (
            (MockFleet([VehicleSpec(0, 1, SOUTH, params={"NOPE": 1})], base_port=base),
             "NOPE"),
            (MockFleet([VehicleSpec(0, 1, SOUTH, signing_key=bad)], base_port=base),
             "signing key"),
            (MockFleet([VehicleSpec(0, 1, SOUTH, gcs_port=gcs),
                        VehicleSpec(1, 2, SOUTH, gcs_port=gcs)], base_port=base),
             "already used")):
        with pytest.raises(FleetConfigError, match=needle):
            fleet.start()
        assert fleet.procs == []


def test_executor_sitl_speedup_and_base_port_checked_in_one_line(tmp_path):
    fifo = tmp_path / "mission.yaml"
    os.mkfifo(fifo)
    for args, needle in ((["--speedup", "1e308"], "--speedup"),
                         (["--speedup", "inf"], "--speedup"),
                         # executor fly's bound (python -m sitl_mock alone takes up to 1000)
                         (["--speedup", "500"], "at most 100"),
                         (["--base-port", "70000"], "--base-port"),
                         (["--count", "0"], "--count"),
                         (["--spacing", "-5"], "--spacing"),
                         (["--spacing", "nan"], "--spacing"),
                         (["--mission", str(fifo)], "not a regular file"),
                         (["--mission", str(tmp_path)], "is a directory")):
        r = subprocess.run([sys.executable, "-m", "executor", "sitl", *args],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, (args, r.stderr)
        assert needle in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def _mission_yaml(tmp_path: Path, base: int) -> tuple[Path, dict]:
    doc = yaml.safe_load(SCENARIO.read_text())
    doc["world"]["origin"] = {"lat": SOUTH[0], "lon": SOUTH[1], "alt": SOUTH[2]}
    urls = [f"udpin://127.0.0.1:{base}", f"udpout://127.0.0.1:{base + 1}",
            f"tcp://127.0.0.1:{base + 2}"]
    for i, v in enumerate(doc["vehicles"]):
        v["url"] = urls[i]
        v["sysid"] = 11 + i
        v["autopilot"] = "ardupilot" if i == 2 else "px4"
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path, doc


def _start(args: list[str], n: int) -> tuple[subprocess.Popen, list[str]]:
    proc = subprocess.Popen([sys.executable, "-m", "executor", "sitl", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = [proc.stdout.readline() for _ in range(n + 1)]
    assert f"{n} vehicle(s) up" in lines[-1], (lines, proc.poll())
    return proc, lines[:-1]


def _stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 0
    err = proc.stderr.read()
    proc.stdout.close()
    proc.stderr.close()
    return err


def _expected_home(doc: dict, i: int) -> tuple[float, float]:
    from vehicles.frames import Geodetic, enu_to_geodetic

    start = doc["vehicles"][i]["start"]
    o = doc["world"]["origin"]
    g = enu_to_geodetic(Geodetic(o["lat"], o["lon"], o["alt"]), (start[0], start[1], 0.0))
    return g.lat, g.lon


def test_executor_sitl_mission_starts_each_vehicle_at_its_start_and_url(tmp_path):
    base = free_block(2, PX4_BANK)
    path, doc = _mission_yaml(tmp_path, base)
    proc, lines = _start(["--mission", str(path), "--speedup", "2", "--ready-delay", "0.5",
                          "--state-dir", str(tmp_path)], 3)
    try:
        assert [ln.split()[3] for ln in lines] == [v["url"] for v in doc["vehicles"]]
        assert [ln.split()[2] for ln in lines] == ["px4", "px4", "ardupilot"]
        # udpin: the mock sends to the ground station's port
        g = Gcs(base)
        try:
            assert g.wait_connected(30).get_srcSystem() == 11
            home = g.wait_msg("HOME_POSITION", 30)
            lat, lon = _expected_home(doc, 0)
            north, east = MapProjection(lat, lon).project(home.latitude * 1e-7,
                                                          home.longitude * 1e-7)
            assert math.hypot(north, east) < 0.05
        finally:
            g.close()
        # udpout: the ground station talks to the mock's port first
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.2)
        mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        s.sendto(mav.heartbeat_encode(M.MAV_TYPE_GCS, 0, 0, 0, 0).pack(mav),
                 ("127.0.0.1", base + 1))
        parser = M.MAVLink(None)
        got = None
        deadline = time.monotonic() + 30
        while got is None and time.monotonic() < deadline:
            try:
                data, _ = s.recvfrom(65536)
            except TimeoutError:
                continue
            got = next((m for m in parser.parse_buffer(data) or []
                        if m.get_type() == "HEARTBEAT"), None)
        s.close()
        assert got is not None and got.get_srcSystem() == 12
        # tcp: the mock is a TCP server, as ArduPilot SITL on 5760
        t = socket.create_connection(("127.0.0.1", base + 2), timeout=20)
        t.settimeout(0.2)
        t.sendall(mav.heartbeat_encode(M.MAV_TYPE_GCS, 0, 0, 0, 0).pack(mav))
        hb = None
        deadline = time.monotonic() + 30
        parser = M.MAVLink(None)
        while hb is None and time.monotonic() < deadline:
            try:
                data = t.recv(65536)
            except TimeoutError:
                continue
            hb = next((m for m in parser.parse_buffer(data) or []
                       if m.get_type() == "HEARTBEAT"), None)
        t.close()
        assert hb is not None and hb.get_srcSystem() == 13
        assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    finally:
        err = _stop(proc)
    assert "Traceback" not in err


def test_executor_sitl_mission_from_a_plan_file(tmp_path):
    from planning.mission import load_mission
    from planning.plan_io import write_plan
    from planning.trajectory import Plan, VehicleTrajectory

    base = free_block(2, PX4_BANK)
    path, doc = _mission_yaml(tmp_path, base)
    mission = load_mission(path)
    t = np.linspace(0, 2, 21)
    trajs = {v.id: VehicleTrajectory(v.id, t, np.tile(v.start, (21, 1)), np.zeros((21, 3)),
                                     np.zeros((21, 3)), np.zeros(21))
             for v in mission.vehicles}
    plan_path = write_plan(Plan(mission=mission, trajectories=trajs, feasible=True),
                           tmp_path / "plan.mcap")
    proc, lines = _start(["--mission", str(plan_path), "--ready-delay", "0.5",
                          "--state-dir", str(tmp_path)], 3)
    try:
        homes = [tuple(float(x) for x in ln.split()[5].split(",")[:2]) for ln in lines]
        for i, (lat, lon) in enumerate(homes):
            elat, elon = _expected_home(doc, i)
            assert lat == pytest.approx(elat, abs=1e-6) and lon == pytest.approx(elon, abs=1e-6)
            assert lat < 0  # southern hemisphere
    finally:
        _stop(proc)


def test_executor_sitl_mission_refuses_urls_it_cannot_serve(tmp_path):
    base = free_block(2, PX4_BANK)
    path, doc = _mission_yaml(tmp_path, base)
    for url, needle in (("tcpin://127.0.0.1:5760", "tcpin"),
                        ("udpin://10.0.0.7:14540", "loopback"),
                        ("serial:///dev/ttyUSB0:57600", "serial")):
        doc["vehicles"][1]["url"] = url
        path.write_text(yaml.safe_dump(doc))
        r = subprocess.run([sys.executable, "-m", "executor", "sitl", "--mission", str(path)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        line = r.stderr.strip()
        assert "\n" not in line and doc["vehicles"][1]["id"] in line and needle in line, line
    missing = subprocess.run([sys.executable, "-m", "executor", "sitl", "--mission",
                              str(tmp_path / "nope.yaml")], capture_output=True, text=True,
                             timeout=120)
    assert missing.returncode == 2 and "nope.yaml" in missing.stderr


CTRL_C_PARENT = """
import os, signal, sys, time
from sitl_mock.launcher import MockFleet, VehicleSpec, default_home
signal.signal(signal.SIGINT, lambda *a: print("ground station: SIGINT", flush=True))
base = int(sys.argv[1])
with MockFleet([VehicleSpec(i, i + 1, default_home(i)) for i in range(2)], speedup=2.0,
               ready_delay=0.5, base_port=base) as fleet:
    print("pids", *[p.pid for p in fleet.procs], flush=True)
    sys.stdin.readline()
    print("alive", *fleet.alive(), flush=True)
"""


def test_a_terminal_ctrl_c_reaches_the_ground_station_not_the_vehicles():
    """MockFleet children run in their own session (round-1 request of the flight helper):
    SIGINT to the ground station's process group, as a terminal's Ctrl-C, leaves them flying
    so that the ground station can land them; they stop with the fleet."""
    base = free_block(2, PX4_BANK)
    proc = subprocess.Popen([sys.executable, "-c", CTRL_C_PARENT, str(base)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()[1:]]
        assert len(pids) == 2
        for pid in pids:
            assert os.getsid(pid) == pid != os.getsid(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in the ground station's terminal
        assert proc.stdout.readline().strip() == "ground station: SIGINT"
        proc.stdin.write("\n")
        proc.stdin.flush()
        assert proc.stdout.readline().split() == ["alive", "True", "True"]
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stdin.close()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(_running(p) for p in pids):
        time.sleep(0.05)
    assert not any(_running(p) for p in pids)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
