"""The Foxglove WebSocket server of a flight: the ``foxglove-sdk`` server (never a hand-written
one), on its own :class:`foxglove.Context`, publishing :class:`executor.live.view.Record` s.

Channels carry the flight log's encodings and schemas: JSON records with message encoding
``json`` and the log's ``jsonschema`` schema (same name, same bytes), protobuf records with the
``foxglove.*`` FileDescriptorSet (as :func:`mcap_protobuf.schema.register_schema` writes it).

Latching: when a client subscribes to a channel, the latest latched record of that topic (the
plan and its scene, the whole trail scene, the meta, tasks, robustness) is published again on
a small thread of this module (never on the SDK's callback thread, which must not wait for the
flight's locks), so a client joining mid-flight has the scene at once.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

from executor.live.view import Record, json_schema_data
from executor.log.flightlog import json_bytes

log = logging.getLogger(__name__)


class LiveServerError(RuntimeError):
    """The server could not start (``str()`` says why, one line)."""


class FoxgloveServer:
    """A Foxglove WebSocket server on ``host:port`` (port 0: a free one, see :attr:`port`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, name: str = "stlfleet") -> None:
        import foxglove
        from foxglove.websocket import ServerListener

        self.host = host
        self.context = foxglove.Context()
        self._channels: dict[str, Any] = {}
        self._schemas: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._latch_queue: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self.latched: Callable[[], list[Record]] | None = None
        self.subscriptions = 0
        outer = self

        class Listener(ServerListener):
            def on_subscribe(self, client: Any, channel: Any) -> None:
                outer.subscriptions += 1
                outer._latch_queue.put(channel.topic)

        try:
            self.server = foxglove.start_server(name=name, host=host, port=port,
                                                context=self.context,
                                                server_listener=Listener())
        except Exception as exc:  # noqa: BLE001 - RuntimeError from the SDK (bind, resolve)
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise LiveServerError(f"cannot listen on {host}:{port}: {text}") from None
        self.port: int = int(self.server.port)
        self._thread = threading.Thread(target=self._run_latch, name="foxglove-latch",
                                        daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # ---- channels ----------------------------------------------------------------------------
    def channel(self, rec: Record) -> Any:
        ch = self._channels.get(rec.topic)
        if ch is not None:
            return ch
        from foxglove import Channel, Schema

        with self._lock:
            ch = self._channels.get(rec.topic)
            if ch is not None:
                return ch
            if rec.is_json:
                schema = Schema(name=rec.schema, encoding="jsonschema",
                                data=json_schema_data(rec.topic, rec.schema or ""))
                ch = Channel(rec.topic, schema=schema, message_encoding="json",
                             context=self.context)
            else:
                ch = Channel(rec.topic, schema=self._proto_schema(rec.payload),
                             message_encoding="protobuf", context=self.context)
            self._channels[rec.topic] = ch
        return ch

    def _proto_schema(self, message: Any) -> Any:
        from foxglove import Schema
        from mcap_protobuf.schema import build_file_descriptor_set

        name = type(message).DESCRIPTOR.full_name
        schema = self._schemas.get(name)
        if schema is None:
            schema = Schema(name=name, encoding="protobuf",
                            data=build_file_descriptor_set(type(message)).SerializeToString())
            self._schemas[name] = schema
        return schema

    def advertise(self, records: list[Record]) -> None:
        """Create (advertise) the channels of ``records`` without publishing them."""
        for rec in records:
            self.channel(rec)

    def wants(self, topic: str) -> bool:
        """True unless the channel exists and no client subscribes to it (encoding skipped)."""
        ch = self._channels.get(topic)
        return ch is None or ch.has_sinks()

    # ---- publishing --------------------------------------------------------------------------
    def __call__(self, rec: Record) -> None:
        ch = self.channel(rec)
        if not ch.has_sinks():
            return
        self._log(ch, rec)

    @staticmethod
    def _log(ch: Any, rec: Record) -> None:
        data = json_bytes(rec.payload) if rec.is_json else rec.payload.SerializeToString()
        ch.log(data, log_time=rec.ns)

    def _run_latch(self) -> None:
        while True:
            topic = self._latch_queue.get()
            if topic is None:
                return
            latched = self.latched
            if latched is None:
                continue
            try:
                for rec in latched():
                    if rec.topic == topic:
                        self._log(self.channel(rec), rec)
            except Exception:  # noqa: BLE001 - a viewer problem never stops the flight
                log.exception("foxglove: cannot republish %s", topic)

    def close(self) -> None:
        self._latch_queue.put(None)
        try:
            self.server.stop()
        except Exception:  # noqa: BLE001 - stopping twice, or after the SDK's atexit
            log.debug("foxglove server stop", exc_info=True)
        self._thread.join(timeout=2.0)


__all__ = ["FoxgloveServer", "LiveServerError"]
