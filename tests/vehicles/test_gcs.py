"""GCS forwarding: every vehicle's frames reach a pymavlink "GCS" unchanged (own system id,
signatures intact); read-only drops and counts what the GCS sends; with control, commands are
routed to the addressed vehicle and reported (takeover), never around signing."""

from __future__ import annotations

import socket
import time

import pytest
from fake_vehicle import FakeVehicle
from ports import free_block, free_port

from vehicles.gcs import GcsForwarder
from vehicles.link import LinkError, LinkHub, MavLink, mavlink
from vehicles.signing import SigningConfig, signing_timestamp

KEY = bytes(range(7, 39))


class Gcs:
    """A ground control station on 127.0.0.1:port, as QGroundControl listens on 14550."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        if key is not None:
            for m in (self.parser, self.mav):
                m.signing.secret_key = key
                m.signing.timestamp = signing_timestamp()
            self.mav.signing.link_id = 3
        self.peer: tuple[str, int] | None = None
        self.messages: list = []
        self.datagrams: list[bytes] = []

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.peer = addr
            self.datagrams.append(data)
            self.messages += [m for m in self.parser.parse_buffer(data) or []
                              if m.get_type() != "BAD_DATA"]

    def send(self, msg, signed: bool = False) -> None:
        self.mav.signing.sign_outgoing = signed
        assert self.peer is not None
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, 4))

    def close(self) -> None:
        self.sock.close()


def _wait(pred, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def _fleet(base: int, hub: LinkHub, keys=(None, None)):
    """Two fakes: the links listen on base, base + 1; the fakes bind base + 40, base + 41."""
    fakes = [FakeVehicle(base + i, sysid=i + 1, heartbeat_hz=10.0, position_hz=10.0,
                         key=keys[i]) for i in range(2)]
    for f in fakes:
        f.__enter__()
    links = [MavLink(f"udpin://127.0.0.1:{base + i}", hub=hub, name=f"uav{i + 1}",
                     signing=SigningConfig(keys[i]) if keys[i] else None).open()
             for i in range(2)]
    for link in links:
        assert link.wait_heartbeat(5.0)
    return fakes, links


def _close(fakes, links, hub, fw, gcs) -> None:
    fw.close()
    for link in links:
        link.close()
    for f in fakes:
        f.__exit__()
    hub.close()
    gcs.close()


def test_every_vehicle_reaches_the_gcs_unchanged_and_read_only_drops() -> None:
    hub = LinkHub()
    port = free_port()
    gcs = Gcs(port)
    fakes, links = _fleet(free_block(42), hub, keys=(KEY, None))
    events = []
    fw = GcsForwarder([f"udpout://127.0.0.1:{port}"], hub=hub, on_event=events.append).open()
    try:
        captured: list[bytes] = []
        links[0].add_raw_listener(captured.append)
        for vid, link in zip(("uav1", "uav2"), links, strict=True):
            fw.attach(vid, link)
        gcs.pump(1.0)
        systems = {m.get_srcSystem() for m in gcs.messages if m.get_type() == "HEARTBEAT"}
        assert systems == {1, 2}
        assert any(m.get_type() == "LOCAL_POSITION_NED" for m in gcs.messages)
        # uav1's frames arrive as they left the vehicle: signed with its key, bytes equal
        signed = [d for d in gcs.datagrams if d[5] == 1]
        assert signed and all(d[2] & 1 for d in signed)
        assert set(signed) <= set(captured)
        # read-only: a mode change from the GCS is dropped, reported, and denied to the GCS
        gcs.heartbeat()
        for _ in range(3):
            gcs.send(gcs.mav.command_long_encode(2, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                                 1, 4, 3, 0, 0, 0, 0))
        gcs.pump(0.3)
        stats = fw.stats()[0]
    finally:
        _close(fakes, links, hub, fw, gcs)
    assert not [m for _, m in fakes[1].commands if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert stats.dropped == {"COMMAND_LONG": 3} and stats.heartbeats == 1
    assert stats.forwarded > 10 and stats.routed == 0
    # once at first; the repeats within the rate limit counted, reported at close
    refused = [e for e in events if e.kind == "refused"]
    assert [e.count for e in refused] == [1, 2]
    assert "COMMAND_LONG MAV_CMD_DO_SET_MODE dropped" in refused[0].text
    assert "--gcs-control" in refused[0].text and refused[0].vehicle_id == "uav2"
    assert "2 more times" in refused[1].text and refused[1].vehicle_id == "uav2"
    acks = [m for m in gcs.messages if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 3 and stats.denied == 3
    assert all(a.get_srcSystem() == 2 and a.result == mavlink.MAV_RESULT_DENIED for a in acks)


def test_control_routes_commands_and_reports_takeover() -> None:
    hub = LinkHub()
    port = free_port()
    gcs = Gcs(port)
    fakes, links = _fleet(free_block(42), hub)
    events = []
    fw = GcsForwarder([f"udpout://127.0.0.1:{port}"], hub=hub, control=True,
                      on_event=events.append).open()
    try:
        fw.attach("uav1", links[0])
        fw.attach("uav2", links[1])
        gcs.pump(0.5)
        gcs.heartbeat()
        gcs.send(gcs.mav.command_long_encode(2, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                             1, 4, 3, 0, 0, 0, 0))
        gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                             32, -1, 0, 0, 0, 0, 0))
        gcs.send(gcs.mav.param_request_list_encode(9, 1))  # nobody has system id 9
        gcs.pump(0.6)
        stats = fw.stats()[0]
    finally:
        _close(fakes, links, hub, fw, gcs)
    modes = [m for _, m in fakes[1].commands if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert len(modes) == 1 and modes[0].get_srcSystem() == 255  # the GCS's own frame
    assert not [m for _, m in fakes[0].commands
                if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and m.param1 == 32]
    acks = [m for m in gcs.messages if m.get_type() == "COMMAND_ACK"
            and m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert acks and acks[0].get_srcSystem() == 2  # the vehicle's answer came back
    denied = [m for m in gcs.messages if m.get_type() == "COMMAND_ACK"
              and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert len(denied) == 1 and denied[0].result == mavlink.MAV_RESULT_DENIED
    assert denied[0].get_srcSystem() == 1 and denied[0].target_system == 255
    routed = [e for e in events if e.kind == "routed"]
    assert len(routed) == 1 and routed[0].vehicle_id == "uav2" and routed[0].takeover
    assert routed[0].mode == (1.0, 4.0, 3.0)
    refused = sorted(e.text for e in events if e.kind == "refused")
    assert len(refused) == 2 and any("never forwarded" in t for t in refused)
    assert any("no vehicle has system id 9" in t for t in refused)
    assert stats.routed == 1


def test_control_never_bypasses_signing() -> None:
    hub = LinkHub()
    port = free_port()
    gcs = Gcs(port, key=KEY)
    fakes, links = _fleet(free_block(42), hub, keys=(KEY, None))
    events = []
    fw = GcsForwarder([f"udpout://127.0.0.1:{port}"], hub=hub, control=True,
                      on_event=events.append).open()
    try:
        fw.attach("uav1", links[0])
        gcs.pump(0.5)
        gcs.heartbeat()
        arm = gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                          1, 0, 0, 0, 0, 0, 0)
        gcs.send(arm)  # unsigned: refused, and denied in uav1's name, signed with its key
        gcs.pump(0.3)
        assert not fakes[0].armed
        (ack,) = [m for m in gcs.messages if m.get_type() == "COMMAND_ACK"]
        assert ack.result == mavlink.MAV_RESULT_DENIED and ack.get_srcSystem() == 1
        assert ack.get_signed()  # verified by the GCS's parser, which holds the key
        gcs.send(arm, signed=True)  # signed with the vehicle's key: routed
        assert _wait(lambda: fakes[0].armed)
    finally:
        _close(fakes, links, hub, fw, gcs)
    kinds = [e.kind for e in events]
    assert "refused" in kinds and "routed" in kinds
    refusal = next(e for e in events if e.kind == "refused")
    assert "uav1 is signed" in refusal.text


def test_gcs_urls_are_checked() -> None:
    with pytest.raises(LinkError, match="GCS forwarding takes udpout"):
        GcsForwarder(["tcp://127.0.0.1:5760"]).open()
    with pytest.raises(LinkError, match="not an IPv4"):
        GcsForwarder(["udpout://300.1.1.1:14550"]).open()
    with pytest.raises(LinkError):
        GcsForwarder([])
