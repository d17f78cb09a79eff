"""The flight log: ``flight-<time>.mcap``, written while flying, readable even if cut short.

Format version 1
================
An MCAP file (profile ``stlfleet-flight``), chunked (64 KiB chunks, zstd), the chunk in progress
finished and the file flushed and fsync'ed at least every ``flush_period`` (0.5 s), so a log cut
by SIGKILL or power loss is readable up to its last flushed chunk with a non-seeking reader.
``log_time`` of every message is the wall clock (ns since the epoch) — the embedded plan too, at
the flight's start (so the log's timeline is the flight's) — and the payloads carry ``t``,
the executor clock in seconds (since the executor started; at a speedup K it runs K times faster
than the wall clock, like the mocks' simulated time). The ``mission_start`` event carries
``clock_offset``, the executor clock at mission time 0: mission time = t − clock_offset.
:func:`read_flight_log` returns mission times (``t`` as recorded when the mission never began).

==================================  ==========  ================================================
topic                               encoding    content
==================================  ==========  ================================================
``/flight/meta``                    json        once: version, mission, vehicle ids, Ts, speedup,
                                                autopilots, URLs, start time (ns)
``/stlfleet/...`` (plan_io)         json        the plan flown: plan_io's mission, plan and
                                                trajectory channels and its scene (protobuf),
                                                at the flight's start time (``/plan`` JSON
                                                without plan_io); the reader returns a ``Plan``
``/vehicles/<id>/mavlink/<MSG>``    json        every MAVLink message received from the vehicle,
                                                decoded (``to_dict()``) plus ``t``
``/vehicles/<id>/state``            json        the vehicle state in mission ENU (each
                                                LOCAL_POSITION_NED): t, position, velocity,
                                                position_ned, velocity_ned, roll, pitch, yaw,
                                                mode, armed, offboard, landed, battery_voltage,
                                                battery_remaining, estimator_ok
``/vehicles/<id>/pose``             protobuf    ``foxglove.PoseInFrame`` (frame ``world``: mission
                                                ENU, the frame of the plan's scene)
``/vehicles/<id>/fix``              protobuf    ``foxglove.LocationFix`` (GLOBAL_POSITION_INT)
``/vehicles/<id>/setpoint``         json        every setpoint sent: tick, t, phase, p, v, a, yaw,
                                                yaw_rate (mission ENU: the reference, without
                                                the drag term) and ``ned`` [x y z vx vy vz ax
                                                ay az yaw yaw_rate] as sent in
                                                SET_POSITION_TARGET_LOCAL_NED (acceleration
                                                with the drag feed-forward a + k·v); logs
                                                written before the yaw rate was sent have ten
                                                NED values and no yaw_rate
``/vehicles/<id>/drag``             json        1 Hz: the online drag feed-forward estimate
                                                (:mod:`vehicles.drag`): t, k (1/s), lag (s,
                                                the residual lag of the recent motion, null
                                                without), samples (updates of k so far)
``/vehicles/<id>/command``          json        every command: name, params, result, attempts,
                                                statustext
``/vehicles/<id>/link``             json        link statistics at 1 Hz (heartbeat age, loss,
                                                round-trip latency)
``/flight/events``                  json        events: t, kind, level, vehicle, text (mode and
                                                arming changes, failsafes, phases, refusals)
``/events``                         protobuf    the same events as ``foxglove.Log``
``/operator``                       json        operator actions (interrupts)
``/flight/stats``                   json        at the end: streamer ticks, late, skipped
``/vehicles/<id>/tracking``,        json /      the live view's derived topics
``/flight/robustness``,             protobuf    (:mod:`executor.live.view`), written by it into
``/flight/tasks``, ``/flight/scene``            the log: tracking error, robustness so far,
                                                tasks served, trails and replanned segments
==================================  ==========  ================================================

Disk: :meth:`FlightLogWriter.preflight_problems` (called by the preflight) writes and fsyncs what
is queued (a log that cannot be written is refused there) and refuses a file system with less
than twice :func:`estimate_log_bytes` free. A write error during the flight stops the log, not the
flight: one error (``on_error``, an event), the rest dropped, :meth:`FlightLogWriter.close` never
raises; the file is readable up to its last complete chunk.

Event kinds: connect, preflight, dry_run, arm_refused, armed, disarmed, takeoff, transit,
mission_start (clock_offset, ts, start_tick), mission_end, splice, mode, landed_state,
statustext, offboard_lost, vehicle_lost, link_lost, link_ok, interrupt, hold, land, landed,
abort and the *_failed / land_timeout errors.

:func:`read_flight_log` returns a :class:`FlightLog` with typed per-vehicle arrays.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import os
import queue
import struct
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
PROFILE = "stlfleet-flight"
# the frame of every pose and scene entity: mission ENU metres from world.origin, the same frame
# id as the plan's scene (planning.plan_io.FRAME_ID), so Foxglove's 3D panel shows both at once
MISSION_FRAME = "world"

_STOP = object()
MCAP_MAGIC = b"\x89MCAP0\r\n"
BATCH = 0.02  # s between batches when not paced by the streamer

# JSON schema name of each JSON topic (``<id>``: a vehicle id); the live view uses the same
JSON_SCHEMAS = {
    "/flight/meta": "stlfleet.FlightMeta",
    "/vehicles/<id>/state": "stlfleet.VehicleState",
    "/vehicles/<id>/setpoint": "stlfleet.Setpoint",
    "/vehicles/<id>/command": "stlfleet.Command",
    "/vehicles/<id>/link": "stlfleet.LinkHealth",
    "/vehicles/<id>/drag": "stlfleet.DragEstimate",
    "/flight/events": "stlfleet.Event",
    "/operator": "stlfleet.OperatorAction",
    "/flight/stats": "stlfleet.StreamStats",
}


def default_log_path(directory: str | Path = ".") -> Path:
    """``flight-YYYYmmdd-HHMMSS.mcap`` in ``directory``."""
    return Path(directory) / time.strftime("flight-%Y%m%d-%H%M%S.mcap")


def json_schema(name: str) -> bytes:
    """The (permissive) JSON schema written for a JSON channel named ``name``."""
    return json.dumps({"type": "object", "title": name}).encode()


# ---- message bodies shared by the flight log and the live view --------------------------------

def state_payload(state: Any, t: float) -> dict[str, Any]:
    """``/vehicles/<id>/state`` body: the vehicle state (mission ENU) at executor time ``t``."""
    payload = state.as_dict()
    payload.pop("link", None)  # on /vehicles/<id>/link at 1 Hz
    payload["t"] = t
    return payload


def setpoint_payload(tick: int, t: float, phase: str, enu: np.ndarray,
                     ned: np.ndarray | None) -> dict[str, Any]:
    """``/vehicles/<id>/setpoint`` body; ``enu`` = [p(3), v(3), a(3), ψ(, ψ̇)] mission ENU,
    ``ned`` the row as sent (11 values: with ψ̇; 10 in older logs)."""
    e = np.asarray(enu, dtype=float).tolist()
    return {"tick": tick, "t": t, "phase": phase, "p": e[0:3], "v": e[3:6], "a": e[6:9],
            "yaw": e[9], "yaw_rate": e[10] if len(e) > 10 else None,
            "ned": None if ned is None else np.asarray(ned, float).tolist()}


def drag_payload(t: float, estimate: Any) -> dict[str, Any]:
    """``/vehicles/<id>/drag`` body: a :class:`vehicles.drag.DragEstimate` (k 1/s, residual
    lag s — null when nan —, samples) at executor time ``t``."""
    lag = float(estimate.lag)
    return {"t": t, "k": float(estimate.k), "lag": lag if math.isfinite(lag) else None,
            "samples": int(estimate.samples)}


def event_payload(kind: str, text: str, level: str, vehicle: str | None, t: float,
                  fields: dict[str, Any]) -> dict[str, Any]:
    """``/flight/events`` body."""
    return {"t": t, "kind": kind, "level": level, "vehicle": vehicle, "text": text, **fields}


def pose_message(position: Any, yaw: float, ns: int) -> Any:
    """``/vehicles/<id>/pose``: foxglove.PoseInFrame (frame :data:`MISSION_FRAME`, ENU)."""
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    pose = PoseInFrame(frame_id=MISSION_FRAME)
    pose.timestamp.FromNanoseconds(ns)
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
        float(c) for c in position)
    yaw = float(yaw) if math.isfinite(yaw) else 0.0
    pose.pose.orientation.z = math.sin(yaw / 2)
    pose.pose.orientation.w = math.cos(yaw / 2)
    return pose


def fix_message(latitude: float, longitude: float, altitude: float, vehicle_id: str,
                ns: int) -> Any:
    """``/vehicles/<id>/fix``: foxglove.LocationFix (degrees, metres AMSL)."""
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

    fix = LocationFix(latitude=latitude, longitude=longitude, altitude=altitude,
                      frame_id=vehicle_id)
    fix.timestamp.FromNanoseconds(ns)
    return fix


_LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "critical": 5, "fatal": 5}


def event_log_message(text: str, level: str, vehicle: str | None, ns: int) -> Any:
    """``/events``: the event as foxglove.Log (name = the vehicle, or ``executor``)."""
    from foxglove_schemas_protobuf.Log_pb2 import Log

    entry = Log(level=_LOG_LEVELS.get(level, Log.INFO), message=text,
                name=vehicle or "executor")
    entry.timestamp.FromNanoseconds(ns)
    return entry


def _json_default(value: Any) -> Any:
    if isinstance(value, bytes | bytearray):
        return value.decode("latin-1")
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.floating | np.integer | np.bool_):
        return _jsonable(value.item())
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _jsonable(value: Any) -> Any:
    if isinstance(value, bytes | bytearray):
        return value.decode("latin-1")
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.floating | np.integer):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def json_bytes(payload: Any) -> bytes:
    """Compact JSON, NaN/inf written as null (numpy values accepted)."""
    try:  # fast path: plain data without NaN
        data = json.dumps(payload, allow_nan=False, default=_json_default)
    except ValueError:  # NaN or inf somewhere: null
        data = json.dumps(_jsonable(payload), allow_nan=False, default=_json_default)
    return data.encode()


# ---- how big a flight's log will be ------------------------------------------------------------

# Mean encoded size (bytes, uncompressed) of each record, measured on dry-run logs of the
# wind-turbine mission (3 vehicles, sitl_mock PX4 and ArduPilot flavours, Ts = 0.05 s): the JSON
# of each MAVLink message as logged, the state / setpoint JSON and the protobuf pose / fix.
# Re-measured in round 3 on the PX4 flavour: state 607 (the state grew), setpoint 499 (455
# before: +44 for the yaw rate in ENU and as the 11th NED value; 474 + 44 kept for both
# flavours), drag 80 at 1 Hz (within OTHER_BYTES_PER_S).
RECORD_BYTES = {
    "state": 607, "pose": 74, "setpoint": 518, "fix": 70,
    "HEARTBEAT": 166, "LOCAL_POSITION_NED": 227, "ATTITUDE": 239, "EXTENDED_SYS_STATE": 100,
    "GLOBAL_POSITION_INT": 202, "SYS_STATUS": 541, "BATTERY_STATUS": 410,
    "HOME_POSITION": 262, "ESTIMATOR_STATUS": 366, "POSITION_TARGET_LOCAL_NED": 400,
    "GPS_RAW_INT": 308, "VFR_HUD": 150, "EKF_STATUS_REPORT": 250,
}
# messages the autopilots send unasked (ack, text, timesync, ...) and the 1 Hz link record, per
# vehicle and second (measured: 0.4-0.5 kB/s), and the derived live-view topics (tracking,
# trail, robustness: executor.live) per vehicle and second
OTHER_BYTES_PER_S = 600
VIEW_BYTES_PER_S = 3000
# zstd output / input on those logs: 0.39 (PX4 flavour) and 0.39 (ArduPilot); rounded up so
# that the estimate does not undershoot on other traffic
COMPRESSION = 0.5
# vehicle seconds a flight logs beyond its horizon: connect, preflight, takeoff and transit to
# the first samples, the home hold, the landing and the disarm (measured 10-13 s on the mocks;
# real vehicles land slower)
LOG_OVERHEAD_S = 60.0


@dataclass(frozen=True)
class LogSizeEstimate:
    """Bytes a flight's log is expected to take (see :func:`estimate_log_bytes`)."""

    vehicles: int
    seconds: float  # vehicle seconds logged (horizon + LOG_OVERHEAD_S)
    bytes_per_vehicle_second: float  # on disk (compressed)
    plan_bytes: int  # the embedded plan (compressed)

    @property
    def total(self) -> int:
        return int(self.plan_bytes + self.vehicles * self.seconds
                   * self.bytes_per_vehicle_second)

    def describe(self) -> str:
        return (f"{_mb(self.total)} ({self.vehicles} vehicles x {self.seconds:.0f} s x "
                f"{self.bytes_per_vehicle_second / 1e3:.1f} kB/s + plan "
                f"{_mb(self.plan_bytes)})")


def _mb(n: float) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n / 1e3:.0f} kB"


def estimate_log_bytes(mission: Any, overhead_s: float = LOG_OVERHEAD_S) -> LogSizeEstimate:
    """The log size of a flight of ``mission``: vehicles × (horizon + overhead) × the bytes per
    vehicle-second of the records logged at the rates the driver asks for at this Ts
    (:func:`vehicles.driver.telemetry_rates`: position, heartbeat and setpoints at 1/Ts, ...)
    × :data:`COMPRESSION`, plus the embedded plan (its samples as JSON, compressed)."""
    from vehicles.driver import MSG, telemetry_rates

    ts = float(mission.ts)
    names = {msg_id: name for name, msg_id in MSG.items()}
    per_s = 0.0
    for msg_id, hz in telemetry_rates(ts).items():
        name = names.get(msg_id)
        if name is not None and hz > 0:
            per_s += hz * RECORD_BYTES.get(name, 300)
    position_hz = telemetry_rates(ts).get(MSG["LOCAL_POSITION_NED"], 1.0 / ts)
    global_hz = telemetry_rates(ts).get(MSG["GLOBAL_POSITION_INT"], 0.0)
    per_s += position_hz * (RECORD_BYTES["state"] + RECORD_BYTES["pose"])
    per_s += global_hz * RECORD_BYTES["fix"]
    per_s += (1.0 / ts) * RECORD_BYTES["setpoint"]
    per_s += OTHER_BYTES_PER_S + VIEW_BYTES_PER_S
    samples = int(round(mission.horizon / ts)) + 1
    # ~40 bytes of JSON per number: t, p, v, a, yaw (11 numbers) per sample and vehicle
    plan_raw = 30_000 + len(mission.vehicles) * samples * 11 * 20
    return LogSizeEstimate(len(mission.vehicles), float(mission.horizon) + overhead_s,
                           per_s * COMPRESSION, int(plan_raw * COMPRESSION))


def free_bytes(path: str | Path) -> int | None:
    """Bytes available to this user on the file system that holds ``path`` (its folder if it
    does not exist yet); None if that cannot be asked."""
    p = Path(path)
    for candidate in (p, p.parent if str(p.parent) else Path(".")):
        try:
            st = os.statvfs(candidate)
        except OSError:
            continue
        return int(st.f_bavail) * int(st.f_frsize)
    return None


def log_space_problem(path: str | Path, mission: Any, factor: float = 2.0,
                      already_written: int = 0) -> str | None:
    """One line if the file system of ``path`` has less than ``factor`` × the estimated log
    size of a flight of ``mission`` free (less what is already written), else None."""
    estimate = estimate_log_bytes(mission)
    free = free_bytes(path)
    if free is None:
        return None
    need = factor * max(0, estimate.total - already_written)
    if free < need:
        return (f"flight log {path}: {_mb(free)} free, less than {factor:g} x the "
                f"{estimate.describe()} this flight's log is estimated at")
    return None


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


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------

@dataclass
class FlightEvent:
    t: float
    kind: str
    level: str
    vehicle: str | None
    text: str
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass
class VehicleLog:
    """One vehicle's recorded flight; times are mission seconds, positions mission ENU.

    ``setpoint_tick`` is the streamer tick; a setpoint's mission tick is round(t / Ts).
    """

    vehicle_id: str
    t: np.ndarray  # (K,) times of state samples
    position: np.ndarray  # (K, 3)
    velocity: np.ndarray  # (K, 3)
    yaw: np.ndarray  # (K,)
    mode: list[str]
    armed: np.ndarray  # (K,) bool
    setpoint_tick: np.ndarray  # (S,)
    setpoint_t: np.ndarray  # (S,)
    setpoint_phase: list[str]
    setpoint_p: np.ndarray  # (S, 3)
    setpoint_v: np.ndarray  # (S, 3)
    setpoint_a: np.ndarray  # (S, 3)
    setpoint_yaw: np.ndarray  # (S,)
    # (S, W) as sent: W = 11 (x y z vx vy vz ax ay az ψ ψ̇), 10 in logs written before the yaw
    # rate was sent; a row shorter than the widest (or missing) is padded with nan
    setpoint_ned: np.ndarray
    commands: list[dict[str, Any]]
    link: list[dict[str, Any]]
    telemetry_counts: dict[str, int]
    telemetry_span: dict[str, tuple[float, float]]  # first and last t per MAVLink message
    setpoint_yaw_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (S,) ENU
    # /vehicles/<id>/drag (1 Hz): the drag feed-forward estimate k (1/s), its residual lag
    # (s, nan without recent motion) and the updates of k so far; empty without the topic
    drag_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    drag_k: np.ndarray = field(default_factory=lambda: np.zeros(0))
    drag_lag: np.ndarray = field(default_factory=lambda: np.zeros(0))
    drag_samples: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))


@dataclass
class FlightLog:
    path: Path
    version: int | None
    meta: dict[str, Any]
    vehicles: dict[str, VehicleLog]
    events: list[FlightEvent]
    operator: list[dict[str, Any]]
    plan: Any  # planning.trajectory.Plan (plan_io's channels), a dict (/plan) or None
    truncated: bool
    messages: int
    mission_start: float | None  # executor clock at mission time 0 (None: never started)

    def events_of(self, kind: str, vehicle: str | None = None) -> list[FlightEvent]:
        return [e for e in self.events
                if e.kind == kind and (vehicle is None or e.vehicle == vehicle)]


def _arr(rows: list[Any], width: int | None = None) -> np.ndarray:
    if width is None:
        return np.asarray([math.nan if r is None else r for r in rows],
                          dtype=float).reshape(-1)
    return np.asarray([[math.nan if c is None else c for c in r] for r in rows],
                      dtype=float).reshape(-1, width)


NED_WIDTH = 11  # x y z vx vy vz ax ay az ψ ψ̇ (SET_POSITION_TARGET_LOCAL_NED as sent)
NED_WIDTH_V1 = 10  # before the yaw rate was sent: no ψ̇


def _rows(rows: list[Any], default_width: int) -> np.ndarray:
    """(S, W) of rows of any width (the widest; ``default_width`` when there is none): shorter
    rows and missing (None) ones padded with nan, None values nan."""
    width = max((len(r) for r in rows if isinstance(r, list | tuple)), default=default_width)
    out = np.full((len(rows), width), math.nan)
    for i, r in enumerate(rows):
        if isinstance(r, list | tuple) and r:
            out[i, :len(r)] = [math.nan if c is None else c for c in r]
    return out


_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, length
_CHUNK_HEADER = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc
_OPCODE_CHANNEL, _OPCODE_MESSAGE, _OPCODE_CHUNK = 0x04, 0x05, 0x06
MCAP_MAGIC_START = b"\x89MCAP0\r\n"


class TruncatedLog(EOFError):
    """The file ends inside a record (a log cut by SIGKILL or power loss)."""


def _channel_of(body: bytes) -> tuple[int, str, str]:
    """(id, topic, message encoding) of a Channel record body (MCAP spec: id u16, schema id u16,
    topic string, message encoding string, metadata map)."""
    (channel_id, _schema_id, topic_len) = struct.unpack_from("<HHI", body, 0)
    topic = body[8:8 + topic_len].decode()
    (enc_len,) = struct.unpack_from("<I", body, 8 + topic_len)
    start = 12 + topic_len
    return channel_id, topic, body[start:start + enc_len].decode()


def _messages_in_file_order(stream: Any) -> Iterator[tuple[str, str, bytes]]:
    """(topic, message encoding, payload) of every message, in file order, CRCs checked.

    A minimal MCAP record walker (channels, messages, chunks; everything else skipped unparsed)
    with ``struct``: mcap's per-field reader, which also parses every message index, dominated
    the reading of a long log. Raises :class:`TruncatedLog` where a cut file ends.
    """
    import zlib

    def read_exact(n: int) -> bytes:
        data = stream.read(n)
        if len(data) != n:
            raise TruncatedLog(f"{n - len(data)} bytes missing")
        return data

    if read_exact(8) != MCAP_MAGIC_START:
        raise ValueError("not an MCAP file")
    channels: dict[int, tuple[str, str]] = {}

    def records(data: bytes) -> Iterator[tuple[str, str, bytes]]:
        pos, size = 0, len(data)
        while pos < size:
            opcode, length = _RECORD_HEADER.unpack_from(data, pos)
            body = pos + _RECORD_HEADER.size
            if opcode == _OPCODE_MESSAGE:
                channel_id = _MESSAGE_HEADER.unpack_from(data, body)[0]
                yield (*channels[channel_id], data[body + _MESSAGE_HEADER.size: body + length])
            elif opcode == _OPCODE_CHANNEL:
                cid, topic, encoding = _channel_of(data[body:body + length])
                channels[cid] = (topic, encoding)
            pos = body + length

    while True:
        head = stream.read(_RECORD_HEADER.size)
        if not head:
            raise TruncatedLog("no footer")
        if len(head) != _RECORD_HEADER.size:
            raise TruncatedLog("cut in a record header")
        opcode, length = _RECORD_HEADER.unpack(head)
        if opcode == 0x02:  # footer: the end of a complete file
            return
        body = read_exact(length)
        if opcode == _OPCODE_CHUNK:
            _t0, _t1, size, crc = _CHUNK_HEADER.unpack_from(body, 0)
            pos = _CHUNK_HEADER.size
            (comp_len,) = struct.unpack_from("<I", body, pos)
            compression = body[pos + 4:pos + 4 + comp_len].decode()
            pos += 4 + comp_len
            (data_len,) = struct.unpack_from("<Q", body, pos)
            raw = body[pos + 8:pos + 8 + data_len]
            if compression == "zstd":
                import zstandard

                data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=size)
            elif compression == "lz4":
                import lz4.frame

                data = lz4.frame.decompress(raw)
            elif compression == "":
                data = raw
            else:
                raise ValueError(f"unsupported chunk compression {compression!r}")
            if crc != 0 and zlib.crc32(data) != crc:
                raise ValueError("chunk CRC mismatch")
            yield from records(data)
        elif opcode in (_OPCODE_CHANNEL, _OPCODE_MESSAGE):
            yield from records(head + body)


# per-vehicle topics read
_DECODED = frozenset(("state", "setpoint", "command", "link", "drag"))
_BATCHED = frozenset(("state", "setpoint"))  # most of them: one json.loads for all (40 % less)


def read_flight_log(path: str | Path) -> FlightLog:
    """Read a flight log with a non-seeking reader (works on a truncated file)."""
    path = Path(path)
    raw: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    spans: dict[str, dict[str, list[float]]] = defaultdict(dict)
    mavlink_ends: dict[str, dict[str, list[bytes]]] = defaultdict(dict)
    batched: dict[str, dict[str, list[bytes]]] = defaultdict(lambda: defaultdict(list))
    events: list[FlightEvent] = []
    operator: list[dict[str, Any]] = []
    meta: dict[str, Any] = {}
    plan: Any = None
    plan_messages: dict[str, Any] = {}
    truncated = False
    n = 0
    with open(path, "rb") as f:
        it = _messages_in_file_order(f)  # to the cut, if the file was cut
        while True:
            try:
                topic, encoding, payload = next(it)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - EndOfFile, struct.error, CRC on a cut file
                log.info("%s: truncated (%s)", path, type(exc).__name__)
                truncated = True
                break
            n += 1
            if encoding != "json":
                continue
            if topic.startswith("/vehicles/") and "/mavlink/" in topic:
                # most of a log: count them, decode only the first and the last of each kind
                parts = topic.split("/")
                vid, name = parts[2], parts[4]
                counts[vid][name] += 1
                first_last = mavlink_ends[vid].get(name)
                if first_last is None:
                    mavlink_ends[vid][name] = [payload, payload]
                else:
                    first_last[1] = payload
                continue
            if topic.startswith("/vehicles/"):
                parts = topic.split("/")
                if len(parts) == 4 and parts[3] in _BATCHED:
                    batched[parts[2]][parts[3]].append(payload)  # decoded together below
                    continue
                if parts[-1] not in _DECODED:
                    continue  # derived topics (tracking): not needed to analyse, not decoded
            if topic.startswith("/flight/") and topic not in ("/flight/meta", "/flight/events"):
                continue  # live-view topics (robustness, tasks) and stats
            data = json.loads(payload)
            if topic == "/flight/meta":
                meta = data
            elif topic == "/plan":
                plan = data
            elif topic.startswith("/stlfleet/"):
                plan_messages[topic] = data
            elif topic == "/flight/events":
                events.append(FlightEvent(
                    data.get("t") if data.get("t") is not None else math.nan,
                    data["kind"], data["level"], data.get("vehicle"), data["text"],
                    {k: v for k, v in data.items()
                     if k not in ("t", "kind", "level", "vehicle", "text")}))
            elif topic == "/operator":
                operator.append(data)
            elif topic.startswith("/vehicles/"):
                parts = topic.split("/")
                vid, kind = parts[2], parts[3]
                raw[vid][kind].append(data)
    for vid, kinds in batched.items():
        for kind, payloads in kinds.items():
            try:
                raw[vid][kind] = json.loads(b"[" + b",".join(payloads) + b"]")
            except ValueError:  # say which one
                raw[vid][kind] = [json.loads(p) for p in payloads]
    for vid, ends in mavlink_ends.items():
        for name, (first, last) in ends.items():
            t0, t1 = json.loads(first).get("t"), json.loads(last).get("t")
            if t0 is not None and t1 is not None:
                spans[vid][name] = [t0, t1]
    if plan_messages:
        try:
            from planning.plan_io import plan_from_messages

            plan = plan_from_messages(plan_messages, str(path))
        except (ImportError, ValueError) as exc:
            log.info("%s: embedded plan not readable: %s", path, exc)
    if not truncated:
        # a complete file ends with its footer and the magic; a cut one at some chunk
        with open(path, "rb") as f:
            f.seek(max(0, path.stat().st_size - len(MCAP_MAGIC)))
            truncated = f.read() != MCAP_MAGIC
    starts = [e for e in events if e.kind == "mission_start"]
    offset = float(starts[0].fields.get("clock_offset", 0.0)) if starts else 0.0
    for e in events:
        e.t -= offset
    for entries in raw.values():
        for rows in entries.values():
            for row in rows:
                if isinstance(row.get("t"), int | float):
                    row["t"] -= offset
    for vspans in spans.values():
        for span in vspans.values():
            span[0] -= offset
            span[1] -= offset
    for row in operator:
        if isinstance(row.get("t"), int | float):
            row["t"] -= offset
    vehicles = {}
    for vid in sorted(set(raw) | set(counts)):
        states = [s for s in raw[vid]["state"] if s.get("position") is not None]
        sps = raw[vid]["setpoint"]
        drags = [d for d in raw[vid]["drag"] if isinstance(d.get("t"), int | float)
                 and isinstance(d.get("k"), int | float)]
        vehicles[vid] = VehicleLog(
            vehicle_id=vid,
            t=_arr([s["t"] for s in states]),
            position=_arr([s["position"] for s in states], 3),
            velocity=_arr([s["velocity"] or [math.nan] * 3 for s in states], 3),
            yaw=_arr([s["yaw"] for s in states]),
            mode=[s["mode"] for s in states],
            armed=np.asarray([bool(s["armed"]) for s in states], dtype=bool),
            setpoint_tick=np.asarray([s["tick"] for s in sps], dtype=int),
            setpoint_t=_arr([s["t"] for s in sps]),
            setpoint_phase=[s["phase"] for s in sps],
            setpoint_p=_arr([s["p"] for s in sps], 3),
            setpoint_v=_arr([s["v"] for s in sps], 3),
            setpoint_a=_arr([s["a"] for s in sps], 3),
            setpoint_yaw=_arr([s["yaw"] for s in sps]),
            setpoint_ned=_rows([s.get("ned") for s in sps], NED_WIDTH_V1),
            commands=raw[vid]["command"],
            link=raw[vid]["link"],
            telemetry_counts=dict(counts[vid]),
            telemetry_span={k: (v[0], v[1]) for k, v in spans[vid].items()},
            setpoint_yaw_rate=_arr([s.get("yaw_rate") for s in sps]),
            drag_t=_arr([d.get("t") for d in drags]),
            drag_k=_arr([d.get("k") for d in drags]),
            drag_lag=_arr([d.get("lag") for d in drags]),
            drag_samples=np.asarray([int(d.get("samples") or 0) for d in drags], dtype=int),
        )
    return FlightLog(path=path, version=meta.get("version"), meta=meta, vehicles=vehicles,
                     events=events, operator=operator, plan=plan, truncated=truncated,
                     messages=n, mission_start=offset if starts else None)
