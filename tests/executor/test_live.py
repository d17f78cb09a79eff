"""Live Foxglove during a flight against mock autopilots: a WebSocket client (``websockets``,
the Foxglove WebSocket protocol) subscribes, decodes the Foxglove protobuf schemas and JSON; a
client joining mid-flight gets the scene at once; the shipped layout's topics are published
live and present in the flight log; the log's timeline lies within the flight."""

from __future__ import annotations

import argparse
import asyncio
import base64
import dataclasses
import json
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fly_support import fly_with_mocks, mission_on_ports
from ports import free_block

from executor.analysis.analysis import analyze_file
from executor.cli.options import InputError
from executor.live import add_live_arguments, attach, attach_from_args, foxglove_endpoint
from executor.live.layout import LAYOUT_PATH, layout_topics
from executor.live.server import FoxgloveServer

PROTO = {
    "foxglove.SceneUpdate": ("foxglove_schemas_protobuf.SceneUpdate_pb2", "SceneUpdate"),
    "foxglove.PoseInFrame": ("foxglove_schemas_protobuf.PoseInFrame_pb2", "PoseInFrame"),
    "foxglove.Log": ("foxglove_schemas_protobuf.Log_pb2", "Log"),
    "foxglove.LocationFix": ("foxglove_schemas_protobuf.LocationFix_pb2", "LocationFix"),
}


def _proto_class(name: str) -> Any:
    import importlib

    module, cls = PROTO[name]
    return getattr(importlib.import_module(module), cls)


@dataclass
class Received:
    topic: str
    log_time: int
    data: Any  # a dict (json) or a protobuf message
    wall: float


@dataclass
class LiveClient:
    """A Foxglove WebSocket client in a thread (protocol: the server sends ``serverInfo`` and
    ``advertise`` text frames; the client sends ``subscribe``; each message is a binary frame
    0x01, subscription id u32 LE, log time u64 LE, payload). Subscribes to ``topics`` (None:
    all) as they are advertised and decodes what arrives."""

    url: str
    topics: set[str] | None = None
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    messages: list[Received] = field(default_factory=list)
    subprotocol: str | None = None
    error: BaseException | None = None
    connected_at: float = 0.0

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self, timeout: float = 30.0) -> LiveClient:
        self._thread.start()
        if not self._connected.wait(timeout) or self.error is not None:
            raise AssertionError(f"no connection to {self.url}: {self.error!r}")
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def of(self, topic: str) -> list[Received]:
        with self._lock:
            return [m for m in self.messages if m.topic == topic]

    def topics_received(self) -> set[str]:
        with self._lock:
            return {m.topic for m in self.messages}

    def wait_for(self, topic: str, timeout: float = 30.0) -> Received:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.of(topic)
            if got:
                return got[0]
            time.sleep(0.02)
        raise AssertionError(f"nothing on {topic} within {timeout} s")

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported to the test
            self.error = exc
            self._connected.set()

    async def _main(self) -> None:
        import websockets

        async with websockets.connect(self.url, max_size=None, subprotocols=[
                "foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            self.subprotocol = ws.subprotocol
            self.connected_at = time.time()
            self._connected.set()
            next_id, subs = 1, {}
            while not self._stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.1)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        new = []
                        for ch in msg["channels"]:
                            self.channels[ch["id"]] = ch
                            if self.topics is None or ch["topic"] in self.topics:
                                subs[next_id] = ch["id"]
                                new.append({"id": next_id, "channelId": ch["id"]})
                                next_id += 1
                        if new:
                            await ws.send(json.dumps({"op": "subscribe",
                                                      "subscriptions": new}))
                    continue
                if frame[0] != 0x01:
                    continue
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                ch = self.channels[subs[sub]]
                payload = bytes(frame[13:])
                data = (json.loads(payload) if ch["encoding"] == "json"
                        else _proto_class(ch["schemaName"]).FromString(payload))
                with self._lock:
                    self.messages.append(Received(ch["topic"], log_time, data, time.time()))

    def schema(self, topic: str) -> tuple[str, str, bytes]:
        ch = next(c for c in self.channels.values() if c["topic"] == topic)
        data = (base64.b64decode(ch["schema"]) if ch.get("schemaEncoding") == "protobuf"
                else ch["schema"].encode())
        return ch["schemaName"], ch.get("schemaEncoding", ""), data


@pytest.fixture(scope="module")
def live_flight(tmp_path_factory, turbine_plan):
    """The wind-turbine plan flown by three mock PX4s (x2) with the live view on: client A
    connected from the start, client B joining two seconds into the mission."""
    tmp = tmp_path_factory.mktemp("live")
    mission = mission_on_ports(free_block(70))
    plan = dataclasses.replace(turbine_plan, mission=turbine_plan.mission.model_copy(
        update={"vehicles": mission.vehicles}))
    got: dict[str, Any] = {}

    def setup(flight) -> None:
        server = FoxgloveServer("127.0.0.1", 0)
        live = attach(flight, plan, server=server)
        live.view.record_timing = True
        got["live"] = live
        got["a"] = LiveClient(server.url).start()

        def join_late() -> None:
            try:
                while not flight.mission_time() >= 2.0:  # nan before the start
                    time.sleep(0.02)
                got["b_joined_mission_time"] = flight.mission_time()
                got["b"] = LiveClient(server.url, {"/stlfleet/scene", "/flight/scene",
                                                   "/vehicles/uav1/pose"}).start()
            except BaseException as exc:  # noqa: BLE001
                got["b_error"] = exc

        threading.Thread(target=join_late, daemon=True).start()

    result, _flight, log = fly_with_mocks(plan, 2.0, tmp, setup=setup)
    time.sleep(0.5)  # the last messages on their way
    for name in ("a", "b"):
        if name in got:
            got[name].stop()
    got["live"].close()
    got.update(result=result, log=log, path=tmp / "flight.mcap", plan=plan)
    ticks = np.array(got["live"].view.tick_seconds) * 1e6
    print(f"live view per tick (CPU, µs): median {np.median(ticks):.0f}, p99 "
          f"{np.percentile(ticks, 99):.0f}, max {ticks.max():.0f} over {len(ticks)} ticks")
    return got


def test_flight_flew_with_the_live_view(live_flight) -> None:
    assert live_flight["result"].ok, live_flight["result"]
    assert "b_error" not in live_flight, live_flight.get("b_error")


def test_client_decodes_scene_poses_and_json(live_flight) -> None:
    a = live_flight["a"]
    assert a.subprotocol == "foxglove.sdk.v1"
    scene = a.wait_for("/stlfleet/scene").data
    ids = {e.id for e in scene.entities}
    assert {"workspace", "path/uav1", "path/uav3", "home/uav2"} <= ids
    assert any(i.startswith("obstacle/") for i in ids) and any(i.startswith("target/")
                                                                for i in ids)
    assert any(i.startswith("blade/") for i in ids)
    trails = [e for m in a.of("/flight/scene") for e in m.data.entities
              if e.id.startswith("trail/uav2/")]
    assert trails and max(len(e.lines[0].points) for e in trails) >= 2
    poses = a.of("/vehicles/uav1/pose")
    assert len(poses) > 50 and poses[-1].data.frame_id == "world"
    z = [m.data.pose.position.z for m in poses]
    assert max(z) > 1.0  # it flew
    logs = a.of("/events")
    assert any("mission clock started" in m.data.message for m in logs)
    tracking = a.of("/vehicles/uav1/tracking")
    assert tracking and all(m.data["error"] >= 0 for m in tracking)
    setpoints = a.of("/vehicles/uav1/setpoint")
    assert setpoints and len(setpoints[-1].data["p"]) == 3
    states = a.of("/vehicles/uav1/state")
    assert any(m.data["armed"] for m in states) and states[-1].data["mode"]
    robustness = a.of("/flight/robustness")
    assert robustness and "overall" in robustness[-1].data


def test_late_client_gets_the_scene_at_once(live_flight) -> None:
    b = live_flight["b"]
    assert live_flight["b_joined_mission_time"] >= 2.0
    scene = b.wait_for("/stlfleet/scene")
    trail = b.wait_for("/flight/scene")
    # at once: latched on subscription, not waiting for a later publication (ordering on the
    # server's one send thread, so it holds however loaded the machine is)
    with b._lock:
        order = [m.topic for m in b.messages]
    poses_before = order[:order.index("/stlfleet/scene")].count("/vehicles/uav1/pose")
    assert poses_before <= 5, poses_before
    assert order[:order.index("/flight/scene")].count("/vehicles/uav1/pose") <= 5
    assert "path/uav1" in {e.id for e in scene.data.entities}
    # the trail flown before it joined, not only what came after
    first = {e.id: e for e in trail.data.entities}
    assert {"trail/uav1/0", "trail/uav2/0", "trail/uav3/0"} <= set(first)
    assert b.of("/vehicles/uav1/pose")
    assert b.topics_received() <= {"/stlfleet/scene", "/flight/scene", "/vehicles/uav1/pose"}


def test_layout_topics_are_live_and_in_the_log(live_flight) -> None:
    from mcap.reader import make_reader

    topics = layout_topics(LAYOUT_PATH.read_text())
    a = live_flight["a"]
    missing_live = topics - a.topics_received()
    assert not missing_live, missing_live
    schemas: dict[str, tuple[str, str, bytes]] = {}
    with open(live_flight["path"], "rb") as f:
        summary = make_reader(f).get_summary()
    for ch in summary.channels.values():
        sch = summary.schemas[ch.schema_id]
        schemas[ch.topic] = (sch.name, sch.encoding, bytes(sch.data))
    missing_log = topics - set(schemas)
    assert not missing_log, missing_log
    # the same schemas live and in the log (name, encoding, bytes)
    for topic in sorted(topics | {"/stlfleet/mission", "/stlfleet/trajectory/uav1"}):
        assert a.schema(topic) == schemas[topic], topic


def test_log_times_lie_within_the_flight(live_flight) -> None:
    """The plan channels used to be written at log time 0 (the flight spanned 1970-2026)."""
    from mcap.reader import make_reader

    log = live_flight["log"]
    start = log.meta["start_time_ns"]
    with open(live_flight["path"], "rb") as f:
        reader = make_reader(f)
        times = [(channel.topic, message.log_time, message.publish_time)
                 for _s, channel, message in reader.iter_messages(log_time_order=False)]
        end = reader.get_summary().statistics.message_end_time
    assert end - start < 120e9
    early = [(t, lt) for t, lt, pt in times if lt < start or pt < start]
    assert not early, early[:5]
    assert all(lt <= end for _t, lt, _pt in times)
    plan_times = [lt for t, lt, _pt in times if t.startswith("/stlfleet/")]
    assert plan_times and min(plan_times) - start < 5e9


def test_live_robustness_and_tasks_agree_with_analyze(live_flight) -> None:
    analysis = analyze_file(live_flight["path"])
    last = live_flight["a"].of("/flight/robustness")[-1].data
    assert last["k"] == analysis.mission.timing.steps
    # live: tick snapshots of the states; analyze: every logged state (same grid)
    assert last["overall"] == pytest.approx(analysis.robustness, abs=0.1)
    tasks = live_flight["a"].of("/flight/tasks")[-1].data
    live_served = {t["unit"]: t["vehicle"] for t in tasks["tasks"] if t["done"]}
    analyze_served = {t.unit: t.vehicle for t in analysis.tasks if t.done}
    assert live_served == analyze_served and len(analyze_served) == len(analysis.tasks)


def test_endpoint_option() -> None:
    assert foxglove_endpoint("8765") == ("127.0.0.1", 8765)
    assert foxglove_endpoint(":0") == ("127.0.0.1", 0)
    assert foxglove_endpoint("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert foxglove_endpoint("[::1]:8765") == ("::1", 8765)
    for bad in ("x", "70000", "::1:8765", "[nope]:1", "-1"):
        with pytest.raises(argparse.ArgumentTypeError):
            foxglove_endpoint(bad)
    parser = argparse.ArgumentParser()
    add_live_arguments(parser)
    assert parser.parse_args([]).foxglove is None
    assert parser.parse_args(["--foxglove", "0"]).foxglove == ("127.0.0.1", 0)


def test_port_in_use_is_one_line_bad_input(turbine_plan) -> None:
    class NoFlight:
        log = None
        mission_segments: dict = {}

        def add_tick_callback(self, cb) -> None: ...

        def add_event_callback(self, cb) -> None: ...

        def event(self, *a, **k) -> None: ...

    first = FoxgloveServer("127.0.0.1", 0)
    said: list[str] = []
    try:
        args = argparse.Namespace(foxglove=("127.0.0.1", first.port))
        with pytest.raises(InputError, match=f"--foxglove 127.0.0.1:{first.port}") as err:
            attach_from_args(NoFlight(), turbine_plan, args, say=said.append)
        assert len(str(err.value).splitlines()) == 1
        live = attach_from_args(NoFlight(), turbine_plan,
                                argparse.Namespace(foxglove=("127.0.0.1", 0)), say=said.append)
        try:
            assert live.port and live.port != first.port
            assert said and f"ws://127.0.0.1:{live.port}" in said[-1]
        finally:
            live.close()
    finally:
        first.close()
    assert attach_from_args(NoFlight(), turbine_plan, argparse.Namespace()).server is None


def test_analysis_reports_lag_and_heading(live_flight) -> None:
    analysis = analyze_file(Path(live_flight["path"]))
    assert not analysis.setpoints_differ  # no replan, no lead: the setpoints are the plan
    vids = set(analysis.mission.vehicle_ids)
    assert {t.vehicle_id for t in analysis.safety.tracking} == vids
    assert {t.vehicle_id for t in analysis.safety.tracking_setpoints} == vids
    for tr, sp in zip(analysis.safety.tracking, analysis.safety.tracking_setpoints, strict=True):
        assert tr.lag is not None and -0.5 < tr.lag < 1.0
        assert 0 <= tr.heading_median_deg <= tr.heading_max_deg < 180
        assert tr.median <= tr.maximum
        assert sp.median == pytest.approx(tr.median, abs=0.01)
