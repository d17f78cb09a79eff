"""Pinned vehicle addresses without signing: spoofed telemetry from another address never
reaches the state and is reported once per address; a flood of junk does not starve a pinned
vehicle's telemetry."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time

import pytest
from fake_vehicle import FakeVehicle
from ports import free_block

from vehicles.driver import VehicleDriver
from vehicles.frames import Geodetic
from vehicles.link import LinkHub, MavLink, mavlink

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
ARMED_OFFBOARD = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | 128


def _wait(pred, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def _spoofer(port: int, gcs_port: int, sysid: int = 1) -> tuple[socket.socket, object]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    return sock, mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def test_spoofed_telemetry_from_another_address_is_dropped_and_reported_once() -> None:
    port = free_block(62)
    with FakeVehicle(port, heartbeat_hz=20.0, position_hz=20.0, position=(1.0, 2.0, -3.0)):
        events = []
        drv = VehicleDriver("uav1", f"udpin://127.0.0.1:{port}", "px4", ORIGIN,
                            on_link_event=lambda vid, ev: events.append(ev))
        try:
            drv.open()
            assert drv.link.wait_heartbeat(5.0)
            assert _wait(lambda: drv.state().position_ned is not None)
            s1, mav1 = _spoofer(port + 60, port)
            s2, mav2 = _spoofer(port + 61, port)
            seen = []
            drv.link.add_listener(lambda m, t: seen.append((m.get_type(), m.get_srcSystem())))
            for _ in range(100):  # 2 s of HEARTBEAT + LOCAL_POSITION_NED at 50 Hz, compressed
                for sock, mav in ((s1, mav1), (s2, mav2)):
                    sock.sendto(mav.heartbeat_encode(2, 12, ARMED_OFFBOARD, 6 << 16, 4).pack(mav),
                                ("127.0.0.1", port))
                    sock.sendto(mav.local_position_ned_encode(0, 99.0, 99.0, -40.0, 5, 5, 0)
                                .pack(mav), ("127.0.0.1", port))
                time.sleep(0.002)
            time.sleep(0.3)
            s = drv.state()
            h = drv.link.health()
            s1.close()
            s2.close()
        finally:
            drv.close()
    assert abs(s.position_ned[0] - 1.0) < 1e-6 and not s.armed and s.mode != "OFFBOARD"
    assert h.spoofed_dropped == 400 and h.pinned == f"127.0.0.1:{port + 40}"
    spoof = [e for e in events if e.kind == "spoof_suspected"]
    assert sorted(e.source for e in spoof) == [f"127.0.0.1:{port + 60}",
                                               f"127.0.0.1:{port + 61}"]
    assert all(e.is_attack and "spoof suspected" in e.message for e in spoof)
    assert [e.kind for e in events].count("pinned") == 1


def test_nothing_is_accepted_from_an_unpinned_address_before_the_first_heartbeat() -> None:
    """With the system id given, a spoofer that speaks first cannot pin the link with
    telemetry; the first *heartbeat* pins it."""
    port = free_block(61)
    link = MavLink(f"udpin://127.0.0.1:{port}", sysid=1).open()
    seen: list[str] = []
    link.add_listener(lambda m, t: seen.append(m.get_type()))
    try:
        sock, mav = _spoofer(port + 60, port)
        for _ in range(10):
            sock.sendto(mav.local_position_ned_encode(0, 9, 9, -9, 0, 0, 0).pack(mav),
                        ("127.0.0.1", port))
        time.sleep(0.2)
        assert seen == [] and link.pinned_address is None
        with FakeVehicle(port, heartbeat_hz=20.0):
            assert link.wait_heartbeat(5.0)
            assert link.pinned_address == f"127.0.0.1:{port + 40}"
        sock.close()
    finally:
        link.close()


def test_udpout_is_pinned_to_its_destination() -> None:
    port = free_block(63)
    link = MavLink(f"udpout://127.0.0.1:{port}").open()
    try:
        assert link.pinned_address == f"127.0.0.1:{port}"
        sock, mav = _spoofer(port + 62, port)
        local = ("127.0.0.1", link._transport.sock.getsockname()[1])  # type: ignore[union-attr]
        for _ in range(5):
            sock.sendto(mav.heartbeat_encode(2, 12, 1, 0, 3).pack(mav), local)
        assert _wait(lambda: link.health().spoofed_dropped == 5)
        assert not link.connected
        sock.close()
    finally:
        link.close()


_FLOOD = textwrap.dedent("""
    import os, random, socket, sys, time
    port, count, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    blob = os.urandom(65536)
    rnd = random.Random(7)
    sizes = [rnd.randint(1024, 32 * 1024) for _ in range(count)]
    # a third starts like a MAVLink 2 frame (0xFD) to cost a parse attempt if ever parsed
    t0 = time.monotonic(); sent = nbytes = 0
    for i, n in enumerate(sizes):
        off = rnd.randrange(0, 65536 - n)
        data = (b"\\xfd" + blob[off + 1: off + n]) if i % 3 == 0 else blob[off: off + n]
        try:
            s.sendto(data, ("127.0.0.1", port)); sent += 1; nbytes += n
        except OSError:
            pass
        due = t0 + seconds * (i + 1) / count
        delay = due - time.monotonic()
        if delay > 0.001:
            time.sleep(delay)
    print(sent, nbytes, time.monotonic() - t0)
""")


@pytest.mark.slow
def test_a_flood_of_junk_does_not_starve_a_pinned_vehicle() -> None:
    """The attack of issue 11: 40 000 junk datagrams (~670 MB) in 3 s on the ground station's
    vehicle port while the vehicle streams. The vehicle must never look lost, and its
    telemetry must keep arriving."""
    port = free_block(41)
    hub = LinkHub()
    with FakeVehicle(port, heartbeat_hz=10.0, position_hz=20.0):
        link = MavLink(f"udpin://127.0.0.1:{port}", hub=hub).open()
        try:
            assert link.wait_heartbeat(5.0)
            time.sleep(0.5)
            received0 = link.health().received
            proc = subprocess.Popen([sys.executable, "-c", _FLOOD, str(port), "40000", "3"],
                                    stdout=subprocess.PIPE, text=True,
                                    env={**os.environ, "PYTHONHASHSEED": "0"})
            worst = 0.0
            lost = False
            while proc.poll() is None:
                h = link.health()
                worst = max(worst, h.message_age)
                lost = lost or h.vehicle_lost
                time.sleep(0.02)
            out = proc.stdout.read() if proc.stdout else ""
            time.sleep(0.3)
            h = link.health()
        finally:
            link.close()
            hub.close()
    sent, nbytes, took = out.split()
    print(f"flood: {sent} datagrams, {int(nbytes) / 1e6:.0f} MB in {float(took):.2f} s; "
          f"vehicle: worst message age {worst:.3f} s (loss timeout {h.loss_timeout:.1f} s), "
          f"{h.received - received0} messages received during it, "
          f"{h.spoofed_dropped} junk datagrams dropped, receiver CPU {hub.cpu:.2f} s")
    assert int(sent) >= 39_000
    assert not lost and worst < h.loss_timeout
    assert h.received - received0 > 30  # telemetry kept arriving (~90 expected in ~3 s)
    assert [e.kind for e in link.events()].count("spoof_suspected") == 1


def test_empty_and_junk_datagrams_before_the_pin_are_counted_not_raised(caplog) -> None:
    """Regression: a zero-length datagram made the receiver raise IndexError (logged with a
    traceback, the rest of that read batch lost)."""
    port = free_block(61)
    link = MavLink(f"udpin://127.0.0.1:{port}").open()
    try:
        sock, _ = _spoofer(port + 60, port)
        for payload in (b"", b"\xfd", b"\xfd\x09\x00", b"\xfe\xff" + b"x" * 300, b"junk"):
            sock.sendto(payload, ("127.0.0.1", port))
        assert _wait(lambda: link.health().bad_data >= 3)
        with FakeVehicle(port, heartbeat_hz=20.0):
            assert link.wait_heartbeat(5.0)
        sock.close()
    finally:
        link.close()
    assert not [r for r in caplog.records if r.exc_info]
