"""The flight log writer (format in :mod:`executor.log.flightlog`): callers enqueue, one
thread encodes, chunks and writes, flushing at least every ``flush_period``."""

from __future__ import annotations

import errno
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from executor.log.records import (
    _STOP,
    BATCH,
    FORMAT_VERSION,
    PROFILE,
    event_log_message,
    event_payload,
    fix_message,
    json_bytes,
    json_schema,
    pose_message,
    setpoint_payload,
    state_payload,
)
from executor.log.size import (
    log_space_problem,
)

log = logging.getLogger(__name__)


class FlightLogWriter:
    """Thread-safe, non-blocking writer: callers enqueue, one thread encodes and writes.

    ``mission_time()`` gives the ``t`` stamped on telemetry (set by the flight loop).

    A write error (ENOSPC, EIO, a device that refuses) stops the log, never the flight: the
    first one is logged once, stored in :attr:`error` and passed to ``on_error(text)`` (once,
    from the writer thread; the flight turns it into one error event), everything queued after
    it is dropped (:attr:`dropped`), and :meth:`close` never raises. The file stays readable up
    to its last complete chunk.
    """

    def __init__(self, path: str | Path, *, flush_period: float = 0.5,
                 chunk_size: int = 64 * 1024, compression: str = "zstd",
                 realtime_priority: int | None = None, stream: Any = None,
                 on_error: Callable[[str], None] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.flush_period = flush_period
        # ``stream``: an open binary file object to write instead of ``path`` (tests)
        self._file = stream if stream is not None else open(self.path, "wb")  # noqa: SIM115
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._closed = False
        self.mission_time = lambda: math.nan
        self.written = 0
        self.dropped = 0
        self.error: str | None = None
        self.on_error = on_error
        self.cpu = 0.0  # s of CPU the writer thread used (set when it ends)
        self._realtime_priority = realtime_priority
        self._window: float | None = None
        self._gate = threading.Event()
        self._stop_event = threading.Event()
        self._bad_kinds: set[str] = set()
        try:
            self._writer.start(profile=PROFILE, library="stlfleet")
        except OSError as exc:
            self._fail(exc)
        self._thread = threading.Thread(target=self._run, name="flightlog", daemon=True)
        self._thread.start()

    # ---- channels (writer thread only, or before the thread runs anything) ---------------
    def _json_channel(self, topic: str, schema_name: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            schema = self._schemas.get(schema_name)
            if schema is None:
                schema = self._writer.register_schema(
                    name=schema_name, encoding="jsonschema", data=json_schema(schema_name))
                self._schemas[schema_name] = schema
            channel = self._writer.register_channel(topic=topic, message_encoding="json",
                                                    schema_id=schema)
            self._channels[topic] = channel
        return channel

    def _proto_channel(self, topic: str, message: Any) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            from mcap_protobuf.schema import register_schema

            name = type(message).DESCRIPTOR.full_name
            schema = self._schemas.get(name)
            if schema is None:
                schema = register_schema(self._writer, type(message))
                self._schemas[name] = schema
            channel = self._writer.register_channel(topic=topic, message_encoding="protobuf",
                                                    schema_id=schema)
            self._channels[topic] = channel
        return channel

    # ---- public API (any thread) -----------------------------------------------------------
    def write_json(self, topic: str, schema: str, payload: dict[str, Any],
                   log_time_ns: int | None = None) -> None:
        self._put(("json", topic, schema, payload, log_time_ns or time.time_ns()))

    def write_proto(self, topic: str, message: Any, log_time_ns: int | None = None) -> None:
        """A protobuf message (a ``foxglove_schemas_protobuf`` class) on ``topic``."""
        self._put(("proto", topic, message, log_time_ns or time.time_ns()))

    def meta(self, **fields: Any) -> None:
        self.write_json("/flight/meta", "stlfleet.FlightMeta",
                        {"version": FORMAT_VERSION, **fields})

    def plan(self, plan: Any) -> None:
        """Embed the plan (plan_io's channels when available, else ``/plan`` JSON), at the log
        time of this call (the flight's start), so the plan lies inside the flight's timeline."""
        self._put(("plan", plan, time.time_ns()))

    def telemetry(self, vehicle_id: str, msg: Any, t_mission: float) -> None:
        self._put(("mavlink", vehicle_id, msg, t_mission, time.time_ns()))

    def state(self, vehicle_id: str, state: Any, t_mission: float) -> None:
        self._put(("state", vehicle_id, state, t_mission, time.time_ns()))

    def setpoint(self, vehicle_id: str, tick: int, t_mission: float, phase: str,
                 enu: np.ndarray, ned: np.ndarray) -> None:
        """``enu`` = [p(3), v(3), a(3), ψ, ψ̇] mission ENU (the reference); ``ned`` = the row
        as sent (11 values, acceleration with the drag term)."""
        self._put(("setpoint", vehicle_id, tick, t_mission, phase, enu, ned, time.time_ns()))

    def command(self, vehicle_id: str, result: Any, t_mission: float) -> None:
        self.write_json(f"/vehicles/{vehicle_id}/command", "stlfleet.Command",
                        {"t": t_mission, **result.as_dict()})

    def link(self, vehicle_id: str, health: Any, t_mission: float) -> None:
        self.write_json(f"/vehicles/{vehicle_id}/link", "stlfleet.LinkHealth",
                        {"t": t_mission, **health.as_dict()})

    def event(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
              t_mission: float | None = None, **fields: Any) -> None:
        self._put(("event", kind, text, level, vehicle,
                   self.mission_time() if t_mission is None else t_mission, fields,
                   time.time_ns()))

    def operator(self, action: str, t_mission: float | None = None, **fields: Any) -> None:
        t = self.mission_time() if t_mission is None else t_mission
        self.write_json("/operator", "stlfleet.OperatorAction",
                        {"t": t, "action": action, **fields})

    def sync(self, timeout: float = 5.0) -> bool:
        """Wait until everything queued so far is written and flushed to disk (fsync); False
        on timeout. A write error shows in :attr:`error` afterwards."""
        if self._closed:
            return False
        done = threading.Event()
        self._queue.put(("sync", done))
        self._gate.set()
        return done.wait(timeout)

    def preflight_problems(self, plan: Any, factor: float = 2.0,
                           timeout: float = 5.0) -> list[str]:
        """What stops a takeoff on the log's side, in words (empty: go): a log that cannot be
        written (what is queued — the meta and the plan — is written and fsync'ed first, so a
        full disk or ``/dev/full`` shows here), or a file system with less than ``factor`` × the
        estimated log size free (:func:`estimate_log_bytes`)."""
        if not self.sync(timeout):
            return [f"flight log {self.path}: not written within {timeout:.0f} s "
                    f"(a stalled disk?)"]
        if self.error is not None:
            return [self.error]
        problem = log_space_problem(self.path, plan.mission, factor, self._size())
        return [problem] if problem else []

    def _size(self) -> int:
        try:
            return int(self._file.tell())
        except (OSError, ValueError, AttributeError):
            return 0

    def close(self) -> None:
        """Write everything queued, the summary and the footer; close the file. Never raises
        (a write error is in :attr:`error`)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._window = None
        self._stop_event.set()
        self._gate.set()
        # wait for the writer thread to drain the queue, however long, while it makes progress;
        # never finish or close the file under a live writer thread
        written = -1
        while self._thread.is_alive() and self.written + self.dropped != written:
            written = self.written + self.dropped
            self._thread.join(timeout=5.0)
        if self._thread.is_alive():
            log.error("flight log %s: the writer thread is stuck; the file is left readable up "
                      "to its last flushed chunk", self.path)
            return
        if self.error is None:
            try:
                self._writer.finish()
            except Exception as exc:  # noqa: BLE001 - OSError mostly; close() never raises
                self._fail(exc)
        try:
            self._file.close()
        except Exception as exc:  # noqa: BLE001 - the last buffered bytes may not fit either
            self._fail(exc)

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _put(self, item: Any) -> None:
        if not self._closed:
            self._queue.put(item)

    def _fail(self, exc: BaseException) -> None:
        """The first write error: remember it, say it once, stop writing."""
        if self.error is not None:
            return
        why = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        self.error = (f"flight log {self.path}: cannot write ({why}); the flight goes on "
                      f"without it, the file is readable up to its last flushed chunk")
        log.error("%s", self.error)
        callback = self.on_error
        if callback is not None:
            try:
                callback(self.error)
            except Exception:  # noqa: BLE001 - the operator hook must not stop the writer
                log.exception("flight log error callback failed")

    # ---- the writer thread -------------------------------------------------------------------
    def pace(self, window: float | None) -> None:
        """Work only in windows opened by :meth:`open_window` (the streamer opens one after
        each tick, for ``window`` s), so encoding never competes with a tick's sends for the
        GIL; None: work whenever there is something to write."""
        self._window = window

    def open_window(self) -> None:
        self._gate.set()

    def _run(self) -> None:
        """Batches: wait for a window (paced) or ``BATCH`` s, write everything queued, repeat.
        Never woken per message, so the receiver does not hand the GIL over per datagram."""
        if self._realtime_priority is not None:
            from vehicles.link import realtime_thread

            realtime_thread(self._realtime_priority)
        next_flush = time.monotonic() + self.flush_period
        while True:
            window = self._window
            if window is not None:
                self._gate.wait(0.1)  # at most 0.1 s: the streamer may have stopped
                self._gate.clear()
                window_end = time.monotonic() + window
            else:
                self._stop_event.wait(BATCH)
                window_end = math.inf
            while time.monotonic() < window_end:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is _STOP:
                    self._drain()
                    self._flush()
                    self.cpu = time.thread_time()
                    return
                self._write(item)
            if time.monotonic() >= next_flush:
                self._flush()
                next_flush = time.monotonic() + self.flush_period

    def _drain(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not _STOP:
                self._write(item)

    def _flush(self) -> None:
        if self.error is not None:
            return
        try:
            self._writer.flush()
            self._file.flush()
        except (OSError, ValueError) as exc:
            self._fail(exc)
            return
        try:
            fd = self._file.fileno()
        except (OSError, ValueError, AttributeError):
            return  # an in-memory stream (tests): flushed as far as it goes
        try:
            os.fsync(fd)
        except OSError as exc:
            if exc.errno not in (errno.EINVAL, errno.EROFS):  # a device or pipe: no fsync
                self._fail(exc)

    def _write(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "sync":
            self._flush()
            item[1].set()
            return
        if self.error is not None:
            self.dropped += 1
            return
        try:
            getattr(self, f"_write_{kind}")(*item[1:])
            self.written += 1
        except OSError as exc:  # the disk: the log stops, the flight goes on
            self.dropped += 1
            self._fail(exc)
        except Exception:  # noqa: BLE001 - a bad message must not stop the log
            self.dropped += 1
            if kind not in self._bad_kinds:  # once per kind, not once per message
                self._bad_kinds.add(kind)
                log.exception("flight log: cannot write a %s record (further ones dropped "
                              "silently)", kind)

    def _add(self, channel: int, payload: bytes, log_time_ns: int) -> None:
        self._writer.add_message(channel_id=channel, log_time=log_time_ns, data=payload,
                                 publish_time=log_time_ns)

    def _write_json(self, topic: str, schema: str, payload: dict[str, Any], ns: int) -> None:
        self._add(self._json_channel(topic, schema), json_bytes(payload), ns)

    def _write_proto(self, topic: str, message: Any, ns: int) -> None:
        self._add(self._proto_channel(topic, message), message.SerializeToString(), ns)

    def _write_plan(self, plan: Any, ns: int) -> None:
        try:
            from planning import plan_io
        except ImportError:
            plan_io = None
        embed = getattr(plan_io, "write_plan_channels", None) if plan_io else None
        if embed is not None:
            # at the flight's start time (contract K5); the plan's per-sample pose channels are
            # left out (the trajectories are in /stlfleet/trajectory/<id>, the paths in the
            # scene): their mission times have no wall time before the mission starts
            embed(self._writer, plan, poses=False, log_time_offset_ns=ns)
            return
        self._write_json("/plan", "stlfleet.Plan", plan_to_dict(plan), ns)

    def _write_mavlink(self, vehicle_id: str, msg: Any, t: float, ns: int) -> None:
        kind = msg.get_type()
        payload = msg.to_dict()
        payload["t"] = t
        self._write_json(f"/vehicles/{vehicle_id}/mavlink/{kind}", f"mavlink.{kind}",
                         payload, ns)
        if kind == "GLOBAL_POSITION_INT":
            self._write_proto(f"/vehicles/{vehicle_id}/fix",
                              fix_message(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                                          vehicle_id, ns), ns)

    def _write_state(self, vehicle_id: str, state: Any, t: float, ns: int) -> None:
        self._write_json(f"/vehicles/{vehicle_id}/state", "stlfleet.VehicleState",
                         state_payload(state, t), ns)
        if state.position is None:
            return
        self._write_proto(f"/vehicles/{vehicle_id}/pose",
                          pose_message(state.position, state.attitude.yaw, ns), ns)

    def _write_setpoint(self, vehicle_id: str, tick: int, t: float, phase: str,
                        enu: np.ndarray, ned: np.ndarray, ns: int) -> None:
        self._write_json(f"/vehicles/{vehicle_id}/setpoint", "stlfleet.Setpoint",
                         setpoint_payload(tick, t, phase, enu, ned), ns)

    def _write_event(self, kind: str, text: str, level: str, vehicle: str | None, t: float,
                     fields: dict[str, Any], ns: int) -> None:
        self._write_json("/flight/events", "stlfleet.Event",
                         event_payload(kind, text, level, vehicle, t, fields), ns)
        self._write_proto("/events", event_log_message(text, level, vehicle, ns), ns)


def plan_to_dict(plan: Any) -> dict[str, Any]:
    """A JSON form of a :class:`planning.trajectory.Plan` (fallback when plan_io is absent)."""
    from planning.mission import mission_to_dict

    return {
        "version": getattr(plan, "version", 1),
        "mission": mission_to_dict(plan.mission),
        "feasible": plan.feasible, "robustness": plan.robustness,
        "trajectories": {vid: {"t": tr.t, "p": tr.p, "v": tr.v, "a": tr.a, "yaw": tr.yaw}
                         for vid, tr in plan.trajectories.items()},
        "assignment": {vid: [vars(v) for v in visits]
                       for vid, visits in plan.assignment.items()},
    }
