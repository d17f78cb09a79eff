"""What a GCS meets on the forward: a refused operator command is reported every time
(rate-limited per message, command and vehicle, repeats counted), answered with a denied
COMMAND_ACK in the vehicle's name; routine reads are only summarised; a GCS with the
executor's system id is warned about; routed traffic is summarised per type.

The forwarder runs on a hand-set clock (the hub on the wall clock), so the rate limits are
exercised without timing assertions: messages sent while the clock stands still fall in one
interval; moving the clock past it releases the counts.
"""

from __future__ import annotations

import threading
import time

from fake_vehicle import FakeVehicle
from ports import free_block, free_port
from pymavlink import mavutil

from vehicles.gcs import GcsForwarder
from vehicles.link import LinkHub, MavLink, mavlink


class HandClock:
    """A clock that moves only when told (``now()`` in seconds, ``speedup`` 1)."""

    speedup = 1.0

    def __init__(self) -> None:
        self.t = 100.0

    def now(self) -> float:
        return self.t


class MavProxyLike:
    """A pymavlink GCS as MAVProxy is: ``mavlink_connection("udpin:…")``, system id 255 unless
    given (MAVProxy's ``--source-system``), a heartbeat, then commands to its target."""

    def __init__(self, port: int, source_system: int = 255) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}",
                                               source_system=source_system,
                                               source_component=190, dialect="common")
        self.messages: list = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() != "BAD_DATA":
                with self._lock:
                    self.messages.append(msg)

    def seen(self, kind: str) -> list:
        with self._lock:
            return [m for m in self.messages if m.get_type() == kind]

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                     0, 0, 4)

    def command(self, sysid: int, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(sysid, 1, command, 0, *p)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


def _wait(pred, what: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.02)
    assert pred(), what


class Setup:
    """Two fake vehicles (system ids 1, 2), their links on one hub, a forwarder to a GCS."""

    def __init__(self, control: bool, source_system: int = 255, **kwargs) -> None:
        base = free_block(42)  # links on base, base + 1; the fakes bind base + 40, + 41
        port = free_port()
        self.clock = HandClock()
        self.hub = LinkHub()
        self.fakes = [FakeVehicle(base + i, sysid=i + 1, heartbeat_hz=10.0) for i in range(2)]
        for f in self.fakes:
            f.__enter__()
        self.links = [MavLink(f"udpin://127.0.0.1:{base + i}", hub=self.hub,
                              name=f"uav{i + 1}").open() for i in range(2)]
        for link in self.links:
            assert link.wait_heartbeat(5.0)
        self.events: list = []
        self.fw = GcsForwarder([f"udpout://127.0.0.1:{port}"], control=control, hub=self.hub,
                               clock=self.clock, on_event=self.events.append, **kwargs).open()
        for i, link in enumerate(self.links):
            self.fw.attach(f"uav{i + 1}", link)
        self.gcs = MavProxyLike(port, source_system)
        _wait(lambda: self.gcs.seen("HEARTBEAT"), "the vehicles' heartbeats at the GCS")
        self.gcs.heartbeat()
        assert self.fw.wait_connected(5.0)

    def of(self, kind: str) -> list:
        return [e for e in list(self.events) if e.kind == kind]

    def close(self) -> None:
        self.fw.close()
        self.gcs.close()
        for link in self.links:
            link.close()
        for f in self.fakes:
            f.__exit__()
        self.hub.close()


ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def test_arm_after_get_home_position_is_reported_and_denied() -> None:
    s = Setup(control=False, summary_interval=30.0)
    try:
        s.gcs.command(1, mavlink.MAV_CMD_GET_HOME_POSITION)  # MAVProxy's, at connect
        s.gcs.command(1, ARM, 1)  # "arm throttle"
        _wait(lambda: len([a for a in s.gcs.seen("COMMAND_ACK") if a.command == ARM]) == 1,
              "the denied ack of the arm")
        _wait(lambda: s.of("refused"), "the refused arm reported")
        # the routine read is not an operator command: counted for the summary, later
        assert [e.command for e in s.of("refused")] == [ARM]
        assert not s.of("dropped")
        s.clock.t += 31.0
        _wait(lambda: s.of("dropped"), "the routine summary")
        stats = s.fw.stats()[0]
    finally:
        s.close()
    assert not s.fakes[0].armed
    (ack,) = [a for a in s.gcs.seen("COMMAND_ACK") if a.command == ARM]
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)  # in uav1's name
    assert (ack.target_system, ack.target_component) == (255, 190)  # to the GCS
    home = [a for a in s.gcs.seen("COMMAND_ACK")
            if a.command == mavlink.MAV_CMD_GET_HOME_POSITION]
    assert len(home) == 1 and home[0].result == mavlink.MAV_RESULT_DENIED
    (refused,) = s.of("refused")
    assert refused.vehicle_id == "uav1" and refused.count == 1
    assert "MAV_CMD_COMPONENT_ARM_DISARM dropped, not passed to uav1" in refused.text
    assert "--gcs-control" in refused.text
    (summary,) = s.of("dropped")
    assert summary.count == 1 and "COMMAND_LONG MAV_CMD_GET_HOME_POSITION 1" in summary.text
    assert stats.dropped == {"COMMAND_LONG": 2} and stats.denied == 2


def test_repeated_arm_within_the_rate_limit_is_one_event_with_a_count() -> None:
    s = Setup(control=False, refusal_interval=5.0)
    try:
        for _ in range(4):
            s.gcs.command(1, ARM, 1)
        s.gcs.command(2, ARM, 1)  # another vehicle: its own report
        s.gcs.command(1, mavlink.MAV_CMD_NAV_LAND)  # another command: its own report
        _wait(lambda: len(s.gcs.seen("COMMAND_ACK")) == 6, "six denied acks")
        _wait(lambda: len(s.of("refused")) == 3, "three reports")
        first = s.of("refused")
        s.clock.t += 5.0  # the interval is over: the repeats are reported, counted
        _wait(lambda: len(s.of("refused")) == 4, "the repeats' report")
        s.clock.t += 10.0  # nothing new: no further report
        time.sleep(0.5)
        after = s.of("refused")
        s.gcs.command(1, ARM, 1)  # a new interval: reported at once again
        _wait(lambda: len(s.of("refused")) == 5, "a later arm reported")
        last = s.of("refused")[-1]
    finally:
        s.close()
    assert {(e.vehicle_id, e.command) for e in first} == {
        ("uav1", ARM), ("uav2", ARM), ("uav1", mavlink.MAV_CMD_NAV_LAND)}
    assert all(e.count == 1 for e in first)
    repeats = after[3]
    assert (repeats.vehicle_id, repeats.command, repeats.count) == ("uav1", ARM, 3)
    assert "3 more times in the last 5 s" in repeats.text
    assert len(after) == 4
    assert (last.vehicle_id, last.command, last.count) == ("uav1", ARM, 1)
    assert all(a.result == mavlink.MAV_RESULT_DENIED for a in s.gcs.seen("COMMAND_ACK"))


def test_a_gcs_with_the_executors_system_id_is_warned_about_once() -> None:
    s = Setup(control=False)
    try:
        s.gcs.heartbeat()
        s.gcs.heartbeat()
        _wait(lambda: s.fw.stats()[0].heartbeats >= 3, "three GCS heartbeats")
    finally:
        s.close()
    (clash,) = s.of("ambiguous")
    assert "system id 255, the executor's own" in clash.text
    assert "MAVProxy --source-system" in clash.text and "QGroundControl" in clash.text


def test_routed_traffic_is_summarised_per_type() -> None:
    s = Setup(control=True, source_system=254, routed_interval=1.0)
    try:
        for i in range(42):  # a parameter fetch
            s.gcs.conn.mav.param_request_read_send(2, 1, b"", i)
        _wait(lambda: s.fw.stats()[0].routed == 42, "42 requests routed")
        during = s.of("routed")
        s.clock.t += 1.0
        _wait(lambda: len(s.of("routed")) == 2, "the summary")
        # a takeover is reported at once, whatever was summarised before
        s.gcs.command(2, mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        _wait(lambda: len(s.of("routed")) == 3, "the takeover")
        s.clock.t += 5.0
        time.sleep(0.5)
        routed = s.of("routed")
    finally:
        s.close()
    assert not s.of("ambiguous")  # 254: no clash
    assert len(during) == 1 and during[0].count == 1 and not during[0].takeover
    assert "PARAM_REQUEST_READ passed to uav2" in during[0].text
    summary = routed[1]
    assert summary.count == 41 and summary.message == "PARAM_REQUEST_READ"
    assert not summary.takeover and "41 more times in the last 1 s" in summary.text
    takeover = routed[2]
    assert takeover.takeover and takeover.mode == (1.0, 4.0, 3.0) and takeover.count == 1
    assert len(routed) == 3  # nothing repeated: no further summary


def test_repeats_still_counted_at_close_are_reported() -> None:
    s = Setup(control=False)
    try:
        for _ in range(3):
            s.gcs.command(2, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
        _wait(lambda: len(s.gcs.seen("COMMAND_ACK")) == 3, "three denied acks")
        assert len(s.of("refused")) == 1
    finally:
        s.close()
    first, repeats = s.of("refused")
    assert first.vehicle_id == repeats.vehicle_id == "uav2"
    assert first.command == repeats.command == mavlink.MAV_CMD_NAV_TAKEOFF
    assert (first.count, repeats.count) == (1, 2)


def test_a_mission_upload_is_refused_with_a_mission_ack() -> None:
    s = Setup(control=False)
    try:
        s.gcs.conn.mav.mission_count_send(1, 1, 3, mavlink.MAV_MISSION_TYPE_FENCE)
        _wait(lambda: s.gcs.seen("MISSION_ACK"), "the mission ack")
        _wait(lambda: s.of("refused"), "the refused upload reported")
    finally:
        s.close()
    (ack,) = s.gcs.seen("MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_DENIED and ack.get_srcSystem() == 1
    assert (ack.target_system, ack.target_component) == (255, 190)
    (refused,) = s.of("refused")
    assert refused.message == "MISSION_COUNT" and refused.vehicle_id == "uav1"
    assert ack.mission_type == mavlink.MAV_MISSION_TYPE_FENCE
    assert s.fakes[0]._fence_upload is None  # nothing reached the vehicle (it would ask
    assert not s.gcs.seen("MISSION_REQUEST_INT")  # for the first item)
