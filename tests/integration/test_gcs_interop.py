"""GCS forwarding (issue 14 §3) with real mocks: a pymavlink "QGroundControl" on loopback sees
every vehicle; its commands are dropped read-only and obeyed with control (a takeover)."""

from __future__ import annotations

import socket
import threading
import time
from collections import defaultdict

from interop import ScaledClock, connect, fleet, specs, wait_for
from ports import free_port

from vehicles.gcs import GcsForwarder
from vehicles.link import LinkHub, mavlink

QGC_SYSID, QGC_COMPID = 255, 190  # QGroundControl's defaults: the executor's ids too


class FakeQgc:
    """Listens on a UDP port as QGroundControl does on 14550, heartbeats at 1 Hz."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=QGC_SYSID, srcComponent=QGC_COMPID)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.peer = None
        self.seen: dict[tuple[int, str], int] = defaultdict(int)
        self.acks: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if self.peer is not None and time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS,
                                                    mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            try:
                data, addr = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            self.peer = addr
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                self.seen[(m.get_srcSystem(), m.get_type())] += 1
                if m.get_type() == "COMMAND_ACK":
                    self.acks.append(m)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peer)
        self.mav.seq = (self.mav.seq + 1) % 256

    def set_mode(self, sysid: int, custom_main: int, custom_sub: int = 0) -> None:
        self.send(self.mav.command_long_encode(
            sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_main, custom_sub, 0, 0, 0, 0))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def test_gcs_sees_every_vehicle_and_commands_need_control():
    clock = ScaledClock()
    hub = LinkHub(clock)
    flavours = ("px4", "ardupilot")
    vs = [specs(2, ap)[i] for i, ap in enumerate(flavours)]
    with fleet(vs) as f:
        drivers = [connect(url, ap, vehicle_id=f"uav{i + 1}", clock=clock, hub=hub)
                   for i, (url, ap) in enumerate(zip(f.urls, flavours, strict=True))]
        try:
            _session(drivers, hub, clock, control=False)
            _session(drivers, hub, clock, control=True)
        finally:
            for d in drivers:
                d.close()
            hub.close()


def _session(drivers, hub, clock, control: bool) -> None:
    port = free_port()
    events: list = []
    fw = GcsForwarder([f"udpout://127.0.0.1:{port}"], control=control, hub=hub, clock=clock,
                      on_event=events.append).open()
    qgc = FakeQgc(port)
    try:
        for d in drivers:
            fw.attach(d.vehicle_id, d.link)
        # every vehicle's heartbeat and position, with its own system id
        for sysid in (1, 2):
            for kind in ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
                wait_for(lambda s=sysid, k=kind: qgc.seen[(s, k)] > 0,
                         f"{kind} of system {sysid} at the GCS")
        assert fw.wait_connected(10.0)
        # the pilot clicks "Land" (PX4 AUTO.LAND: main 4, sub 6) on uav1
        qgc.set_mode(1, 4, 6)
        if not control:
            wait_for(lambda: any(e.kind == "refused" for e in events),
                     "the dropped command reported")
            drop = next(e for e in events if e.kind == "refused")
            assert "DO_SET_MODE" in drop.text and "--gcs-control" in drop.text
            time.sleep(1.0)  # (no mode change may follow)
            assert drivers[0].state().mode == "AUTO.LOITER"
            assert fw.stats()[0].dropped == {"COMMAND_LONG": 1}
        else:
            wait_for(lambda: drivers[0].state().mode == "AUTO.LAND",
                     "uav1 in AUTO.LAND by the GCS")
            routed = next(e for e in events if e.kind == "routed")
            assert routed.takeover and routed.vehicle_id == "uav1"
            assert routed.mode == (1.0, 4.0, 6.0)
            # and the vehicle's ack reaches the GCS
            wait_for(lambda: any(a.command == mavlink.MAV_CMD_DO_SET_MODE for a in qgc.acks),
                     "the ack at the GCS")
            assert drivers[1].state().mode == "STABILIZE"
    finally:
        qgc.close()
        fw.close()
