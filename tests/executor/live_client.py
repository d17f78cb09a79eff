"""A minimal Foxglove WebSocket client for the live tests (the ``websockets`` package).

Protocol (foxglove-sdk server, subprotocol ``foxglove.sdk.v1``; the original
``foxglove.websocket.v1`` is offered too): the server sends JSON text frames ``serverInfo`` and
``advertise`` (channels: id, topic, encoding, schemaName, schema, schemaEncoding); the client
sends ``{"op": "subscribe", "subscriptions": [{"id", "channelId"}]}``; each message arrives as a
binary frame: opcode 0x01, subscription id (u32 LE), log time (u64 LE), payload.
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

PROTO_CLASSES = {
    "foxglove.SceneUpdate": ("foxglove_schemas_protobuf.SceneUpdate_pb2", "SceneUpdate"),
    "foxglove.PoseInFrame": ("foxglove_schemas_protobuf.PoseInFrame_pb2", "PoseInFrame"),
    "foxglove.Log": ("foxglove_schemas_protobuf.Log_pb2", "Log"),
    "foxglove.LocationFix": ("foxglove_schemas_protobuf.LocationFix_pb2", "LocationFix"),
}


def proto_class(name: str) -> Any:
    import importlib

    module, cls = PROTO_CLASSES[name]
    return getattr(importlib.import_module(module), cls)


@dataclass
class Received:
    topic: str
    log_time: int
    data: Any  # decoded: a dict (json) or a protobuf message
    wall: float


@dataclass
class LiveClient:
    """Connects to ``url`` in a thread, subscribes to ``topics`` (None: every channel) as they
    are advertised, and collects the decoded messages."""

    url: str
    topics: set[str] | None = None
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    messages: list[Received] = field(default_factory=list)
    subprotocol: str | None = None
    error: BaseException | None = None

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self, timeout: float = 20.0) -> LiveClient:
        self._thread.start()
        if not self._connected.wait(timeout):
            raise TimeoutError(f"no connection to {self.url}: {self.error}")
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def of(self, topic: str) -> list[Received]:
        with self._lock:
            return [m for m in self.messages if m.topic == topic]

    def wait_for(self, topic: str, timeout: float = 30.0, predicate: Any = None) -> Received:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.of(topic):
                if predicate is None or predicate(m):
                    return m
            time.sleep(0.02)
        raise TimeoutError(f"nothing on {topic} within {timeout} s "
                           f"(advertised: {sorted(c['topic'] for c in self.channels.values())})")

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported to the test
            self.error = exc
            self._connected.set()

    async def _main(self) -> None:
        import websockets

        async with websockets.connect(self.url, subprotocols=["foxglove.sdk.v1",
                                                              "foxglove.websocket.v1"],
                                      max_size=None) as ws:
            self.subprotocol = ws.subprotocol
            self._connected.set()
            next_sub = 1
            subs: dict[int, int] = {}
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
                                subs[next_sub] = ch["id"]
                                new.append({"id": next_sub, "channelId": ch["id"]})
                                next_sub += 1
                        if new:
                            await ws.send(json.dumps({"op": "subscribe",
                                                      "subscriptions": new}))
                    continue
                if frame[0] != 0x01:
                    continue
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                ch = self.channels[subs[sub]]
                payload = bytes(frame[13:])
                if ch["encoding"] == "json":
                    data: Any = json.loads(payload)
                else:
                    data = proto_class(ch["schemaName"]).FromString(payload)
                with self._lock:
                    self.messages.append(Received(ch["topic"], log_time, data, time.time()))


def schema_bytes(channel: dict[str, Any]) -> bytes:
    """The schema of an advertised channel as bytes (protobuf schemas are base64 on the wire)."""
    if channel.get("schemaEncoding") == "protobuf":
        return base64.b64decode(channel["schema"])
    return channel["schema"].encode()
