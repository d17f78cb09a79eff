"""The attacks of issue 11 against the real pair: a foreign process commanding a flying mock,
spoofed telemetry to the ground station's port, a flood of junk on it."""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from interop import Flying, connect, fleet, specs, wait_for, write_key

from vehicles.link import SystemClock, mavlink

ATTACKER_SYSID = 200
FORCE_DISARM = 21196


class Attacker:
    """A process-local MAVLink sender on its own socket (another address), system id 200."""

    def __init__(self, target: tuple[str, int], sysid: int = ATTACKER_SYSID) -> None:
        self.target = target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.received = 0

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.target)
        self.mav.seq = (self.mav.seq + 1) % 256

    def drain(self) -> None:
        while True:
            try:
                self.sock.recvfrom(65536)
            except (TimeoutError, BlockingIOError):
                return
            self.received += 1

    def close(self) -> None:
        self.sock.close()


@pytest.mark.parametrize("signed", [False, True], ids=["pinned", "signed"])
def test_foreign_disarm_and_setpoints_to_a_flying_vehicle_are_refused(signed, tmp_path):
    autopilot = "px4" if not signed else "ardupilot"
    key = write_key(tmp_path / "k.key") if signed else None
    vs = specs(1, autopilot, signing_key=str(tmp_path / "k.key") if signed else None)
    with fleet(vs) as f:
        drv = connect(f.urls[0], autopilot, signing=key)
        try:
            with Flying(drv, altitude=3.0) as fly:
                hold = drv.state().position_ned.copy()
                vehicle_port = f.local_port(f.specs[0])
                bad = Attacker(("127.0.0.1", vehicle_port))
                try:
                    for _ in range(200):  # 200 of each, at most 100 Hz (counted, not timed)
                        bad.send(bad.mav.command_long_encode(
                            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_DISARM,
                            0, 0, 0, 0, 0))
                        bad.send(bad.mav.set_position_target_local_ned_encode(
                            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000,
                            hold[0] + 6.0, hold[1], hold[2], 0, 0, 0, 0, 0, 0, 0, 0))
                        bad.drain()
                        s = drv.state()
                        assert s.armed, "the attacker disarmed the vehicle"
                        time.sleep(0.01)
                    bad.drain()
                    # nothing answered the attacker (no ack, no telemetry)
                    assert bad.received == 0
                finally:
                    bad.close()
                s = drv.state()
                assert s.armed and s.mode == drv.autopilot.offboard_mode
                off = ((s.position_ned - hold)[:2] ** 2).sum() ** 0.5
                assert off < 1.5, f"pulled {off:.1f} m off its setpoint"
                assert fly.stream.sent > 0
        finally:
            drv.close()


def test_spoofed_telemetry_to_the_ground_station_is_dropped_and_reported_once():
    events = []
    with fleet(specs(1, "px4")) as f:
        drv = connect(f.urls[0], "px4", on_link_event=lambda vid, ev: events.append(ev))
        try:
            wait_for(lambda: drv.state().position is not None, "a position")
            real = drv.state()
            gs_port = int(f.urls[0].rsplit(":", 1)[1])
            spoof = Attacker(("127.0.0.1", gs_port), sysid=1)  # the vehicle's own system id
            spoof.mav.srcComponent = 1
            try:
                for _ in range(200):  # 200 of each, at most 100 Hz (counted, not timed)
                    spoof.send(spoof.mav.heartbeat_encode(
                        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4 << 16 | 6 << 24,
                        mavlink.MAV_STATE_ACTIVE))  # "AUTO.LAND, disarmed"
                    spoof.send(spoof.mav.local_position_ned_encode(0, 50.0, 50.0, -20.0,
                                                                   0, 0, 0))
                    s = drv.state()
                    assert s.mode == real.mode
                    assert abs(float(s.position_ned[0])) < 5.0, "a spoofed position got in"
                    time.sleep(0.01)
            finally:
                spoof.close()
            h = drv.state().link
        finally:
            drv.close()
    spoofs = [e for e in events if e.kind == "spoof_suspected"]
    assert len(spoofs) == 1 and spoofs[0].is_attack
    assert "spoof suspected" in spoofs[0].message and f"{spoofs[0].source}" in spoofs[0].message
    assert h.spoofed_dropped >= 300 and not h.vehicle_lost


FLOOD_N = 300_000  # junk datagrams, ~3 s unloaded (a count: the same flood on any machine)
FLOOD = textwrap.dedent("""
    import os, socket, sys, time
    port, count = int(sys.argv[1]), int(sys.argv[2])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    junk = [os.urandom(n) for n in (20, 280, 1400, 16000)]
    for n in range(count):
        try:
            s.sendto(junk[n % 4], ("127.0.0.1", port))
        except OSError:
            pass
    print(count)
""")


def test_a_junk_flood_does_not_make_the_vehicle_lost():
    with fleet(specs(1, "px4")) as f:
        drv = connect(f.urls[0], "px4", clock=SystemClock())
        try:
            wait_for(lambda: drv.state().position is not None, "a position")
            gs_port = int(f.urls[0].rsplit(":", 1)[1])
            before = drv.state().link.received
            lost_seen = []
            done = threading.Event()

            def watch() -> None:
                while not done.is_set():
                    h = drv.state().link
                    if h.vehicle_lost:
                        lost_seen.append(h.describe())
                    time.sleep(0.02)

            watcher = threading.Thread(target=watch, daemon=True)
            watcher.start()
            r = subprocess.run([sys.executable, "-c", FLOOD, str(gs_port), str(FLOOD_N)],
                               capture_output=True, text=True, timeout=120)
            done.set()
            watcher.join()
            h = drv.state().link
        finally:
            drv.close()
    assert int(r.stdout) == FLOOD_N, r.stdout + r.stderr
    assert not lost_seen, lost_seen[:3]
    assert h.received > before + 20  # its telemetry kept coming during the flood
    assert h.spoofed_dropped > 10_000
