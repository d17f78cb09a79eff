"""The MAVLink link: URLs, system id discovery, GCS heartbeat, loss, latency, non-blocking."""

from __future__ import annotations

import threading
import time

import pytest
from fake_vehicle import FakeVehicle
from ports import free_block, free_port

from vehicles.link import LinkAddress, LinkError, MavLink, mavlink, parse_url


class FastClock:
    """Vehicle time at a speedup (like executor.flight.flight.Clock)."""

    def __init__(self, speedup: float) -> None:
        self.speedup = speedup
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup


@pytest.mark.parametrize(("url", "expected"), [
    ("udpin://127.0.0.1:14540", LinkAddress("udpin", "127.0.0.1", 14540)),
    ("udp://:14550", LinkAddress("udpin", "0.0.0.0", 14550)),
    ("udpout://127.0.0.1:14580", LinkAddress("udpout", "127.0.0.1", 14580)),
    ("tcp://127.0.0.1:5760", LinkAddress("tcp", "127.0.0.1", 5760)),
    ("serial:///dev/ttyUSB0:921600", LinkAddress("serial", device="/dev/ttyUSB0", baud=921600)),
    ("serial:///dev/ttyACM0?baud=115200", LinkAddress("serial", device="/dev/ttyACM0",
                                                       baud=115200)),
])
def test_parse_url(url: str, expected: LinkAddress) -> None:
    assert parse_url(url) == expected


@pytest.mark.parametrize(("url", "words"), [
    ("http://127.0.0.1:1", "unknown scheme"), ("udpin://127.0.0.1", "no port"),
    ("udpin://127.0.0.1:99999", "port"), ("serial://", "no serial device"),
    ("serial:///dev/ttyUSB0:fast", "baud"),
])
def test_parse_url_errors(url: str, words: str) -> None:
    with pytest.raises(LinkError, match=words):
        parse_url(url)


def test_sysid_discovered_and_gcs_heartbeat() -> None:
    port = free_block(41)
    with FakeVehicle(port, sysid=7) as fake:
        link = MavLink(f"udpin://127.0.0.1:{port}", clock=FastClock(10.0)).open()
        try:
            assert link.wait_heartbeat(20.0)
            assert link.target_system == 7
            time.sleep(1.0)  # 10 clock seconds: ~10 GCS heartbeats at 1 Hz vehicle time
        finally:
            link.close()
        hbs = [m for m in fake.received if m.get_type() == "HEARTBEAT"]
        assert 7 <= len(hbs) <= 13
        assert all(m.type == mavlink.MAV_TYPE_GCS and m.get_srcSystem() == 255 for m in hbs)
        assert all(m.autopilot == mavlink.MAV_AUTOPILOT_INVALID for m in hbs)


def test_given_sysid_ignores_others() -> None:
    port = free_block(41)
    with FakeVehicle(port, sysid=3):
        link = MavLink(f"udpin://127.0.0.1:{port}", sysid=4).open()
        try:
            assert not link.wait_heartbeat(0.5)
            assert link.health().received == 0
        finally:
            link.close()


def test_loss_from_sequence_numbers_and_latency() -> None:
    port = free_block(41)
    with FakeVehicle(port, heartbeat_hz=200.0, skip_every=5):
        link = MavLink(f"udpin://127.0.0.1:{port}", clock=FastClock(5.0)).open()
        try:
            assert link.wait_heartbeat(10.0)
            # enough messages for the loss figure, read while the stream is fresh (a loaded
            # machine may pause this process: wait for both, never a fixed second)
            deadline = time.monotonic() + 30.0
            while True:
                h = link.health()
                if (h.received > 100 and h.heartbeat_age < 0.5) or time.monotonic() > deadline:
                    break
                time.sleep(0.02)
        finally:
            link.close()
    assert h.received > 100
    # one number skipped before every 5th message: 1 missing per 5 received, loss = 1/6
    assert h.loss == pytest.approx(1 / 6, abs=0.02)
    assert h.latency_ms is not None and h.latency_ms >= 0  # the figure: bench/sitl_bench.py
    assert h.heartbeat_age < 0.5 and h.healthy(max_loss=0.2) and not h.healthy(max_loss=0.1)


def test_receiver_never_blocks_the_sender() -> None:
    port = free_block(41)
    slow = threading.Event()
    with FakeVehicle(port, heartbeat_hz=50.0) as fake:
        link = MavLink(f"udpin://127.0.0.1:{port}").open()
        try:
            assert link.wait_heartbeat(5.0)

            release, returned = threading.Event(), threading.Event()

            def busy(msg: object, t: float) -> None:
                slow.set()
                release.wait(30.0)  # a listener stuck in the receiver thread until released
                returned.set()

            link.add_listener(busy)
            assert slow.wait(2.0)
            for i in range(100):
                link.send(link.mav.named_value_int_encode(i, b"probe", i))
            # every send went out while the listener was still stuck: sends never wait on it
            sent_while_stuck = not returned.is_set()
            release.set()
            link.remove_listener(busy)
            time.sleep(0.5)
        finally:
            release.set()
            link.close()
        assert sent_while_stuck
        probes = [m for m in fake.received if m.get_type() == "NAMED_VALUE_INT"]
        assert len(probes) == 100
        seqs = [m.get_seq() for m in probes]
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))


# ---- URLs and open errors: one-line LinkError, nothing else ---------------------------------

@pytest.mark.parametrize(("url", "words"), [
    ("udpin://[::1:1", "Invalid IPv6 URL"), ("http://127.0.0.1:80", "unknown scheme 'http'"),
    ("udpout://256.0.0.1:14550", "'256.0.0.1' is not an IPv4 address"),
    ("udpin://1.2.3:14550", "not an IPv4"), ("udpin://[1::2::3]:1", "IPv6"),
    ("udpout://127.0.0.1:0", "port 0"), ("udpin://127.0.0.1:-1", "port"),
    ("udpin://ho st:1", "spaces"), ("udpin://a_b!:1", "not a host name"),
    ("127.0.0.1:14540", "not a URL"), ("udpin://127.0.0.1:1/x", "path"),
    ("serial:///dev/ttyUSB0:0", "baud rate 0"), ("udpin://127.0.0.1:14540\n", "control"),
])
def test_bad_urls_are_one_line_link_errors(url: str, words: str) -> None:
    with pytest.raises(LinkError, match=words) as err:
        parse_url(url)
    assert "\n" not in str(err.value)


def test_parse_url_raises_only_link_error() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    prefixes = st.sampled_from(["udpin://", "udpout://", "udp://", "tcp://", "tcpin://",
                                "serial://", "http://", "", "udpin://[", "serial:///dev/"])

    @settings(max_examples=400, deadline=None)
    @given(prefixes, st.text(max_size=40))
    def check(prefix: str, rest: str) -> None:
        try:
            parse_url(prefix + rest)
        except LinkError as exc:
            assert "\n" not in str(exc)

    check()
    for junk in (None, 12, b"udpin://x:1"):
        with pytest.raises(LinkError):
            parse_url(junk)  # type: ignore[arg-type]


def test_ipv6_and_hostnames_parse() -> None:
    assert parse_url("udpin://[::1]:14540") == LinkAddress("udpin", "::1", 14540)
    assert str(parse_url("udpout://[::1]:14550")) == "udpout://[::1]:14550"
    assert parse_url("tcp://localhost:5760").host == "localhost"


def test_open_errors_are_one_line_link_errors() -> None:
    import socket as socket_mod

    holder = socket_mod.socket(socket_mod.AF_INET, socket_mod.SOCK_DGRAM)
    held = free_port()
    holder.bind(("127.0.0.1", held))
    try:
        with pytest.raises(LinkError, match="Address already in use") as err:
            MavLink(f"udpin://127.0.0.1:{held}").open()
        assert str(held) in str(err.value) and "\n" not in str(err.value)
    finally:
        holder.close()
    with pytest.raises(LinkError, match="cannot resolve host 'no-such-host.invalid'"):
        MavLink("udpout://no-such-host.invalid:14550").open()
    with pytest.raises(LinkError, match="cannot resolve host 'no-such-host.invalid'"):
        MavLink("tcp://no-such-host.invalid:5760").open()  # at open, not at the first send
    with pytest.raises(LinkError, match="pyserial|cannot open"):
        MavLink("serial:///dev/ttyNOPE0:57600").open()
    with pytest.raises(LinkError, match="cannot connect"):
        MavLink(f"tcp://127.0.0.1:{free_port(socket_mod.SOCK_STREAM)}").open()  # nobody listens
    with pytest.raises(LinkError, match="cannot bind"):
        MavLink(f"udpin://192.0.2.1:{free_port()}").open()  # not one of this machine's addresses


def test_tcp_links_both_ways() -> None:
    """tcp:// connects to a vehicle's server (ArduPilot SITL's 5760); tcpin:// accepts one
    vehicle and refuses a second client."""
    import socket as socket_mod

    vehicle = mavlink.MAVLink(None, srcSystem=4, srcComponent=1)
    hb = vehicle.heartbeat_encode(2, 3, 1, 0, 3).pack(vehicle)
    server = socket_mod.socket(socket_mod.AF_INET, socket_mod.SOCK_STREAM)
    server_port = free_port(socket_mod.SOCK_STREAM)
    server.bind(("127.0.0.1", server_port))
    server.listen(1)
    link = MavLink(f"tcp://127.0.0.1:{server_port}").open()
    try:
        conn, _ = server.accept()
        conn.sendall(b"\x00junk" + hb[:5])  # junk, then a frame split over two writes
        time.sleep(0.05)
        conn.sendall(hb[5:] + hb)
        assert link.wait_heartbeat(3.0) and link.target_system == 4
        assert link.send(link.mav.named_value_int_encode(0, b"x", 1))
        conn.settimeout(2.0)
        got = mavlink.MAVLink(None)
        got.robust_parsing = True
        deadline = time.monotonic() + 3
        kinds: set[str] = set()
        while "NAMED_VALUE_INT" not in kinds and time.monotonic() < deadline:
            kinds |= {m.get_type() for m in got.parse_buffer(conn.recv(4096)) or []}
        assert "NAMED_VALUE_INT" in kinds
        conn.close()
    finally:
        link.close()
        server.close()
    listen_port = free_port(socket_mod.SOCK_STREAM)
    link = MavLink(f"tcpin://127.0.0.1:{listen_port}").open()
    try:
        c1 = socket_mod.create_connection(("127.0.0.1", listen_port))
        c1.sendall(hb)
        assert link.wait_heartbeat(3.0)
        c2 = socket_mod.create_connection(("127.0.0.1", listen_port))
        time.sleep(0.3)
        assert [e.kind for e in link.events()].count("extra_client") == 1
        c1.close()
        c2.close()
        time.sleep(0.2)
        assert "closed" in [e.kind for e in link.events()]
    finally:
        link.close()
