"""Reading a flight log (format in :mod:`executor.log.flightlog`), also one cut short: a
non-seeking scan of its records in file order, typed per-vehicle arrays in mission time."""

from __future__ import annotations

import json
import logging
import math
import re
import struct
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from executor.log.records import MCAP_MAGIC

log = logging.getLogger(__name__)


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
    # the raw MAVLink the analysis reads on the vehicle's own clock (mission s; boot s):
    # ATTITUDE (N, 4) [t, time_boot_ms/1000, ψ_ned, yawspeed]; ODOMETRY (N, 3)
    # [t, time_usec/1e6, reset_counter]; DISTANCE_SENSOR (N, 3) [t, time_boot_ms/1000,
    # current_distance m] (readings within the sensor's range only); GPS_RAW_INT (N, 4)
    # [t, time_usec/1e6, v_north, v_east] (m/s, from vel and cog; 3-D fixes with both known)
    attitude: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    odometry: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rangefinder: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    gnss: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))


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
# raw MAVLink decoded whole (the rest: first and last only): the vehicle's clock and estimator
_KEPT_MAVLINK = frozenset(("ATTITUDE", "ODOMETRY", "DISTANCE_SENSOR", "GPS_RAW_INT"))
_UNKNOWN_U16 = 65535  # GPS_RAW_INT vel / cog: unknown


# ODOMETRY is ~1 kB of JSON (two covariance arrays) for three numbers: read them directly
_ODOMETRY_FIELDS = (re.compile(rb'"t": (-?[0-9.eE+-]+)'), re.compile(rb'"time_usec": (\d+)'),
                    re.compile(rb'"reset_counter": (\d+)'))


def _odometry_rows(payloads: list[bytes], offset: float) -> np.ndarray:
    rows = []
    for p in payloads:
        found = [rx.search(p) for rx in _ODOMETRY_FIELDS]
        if all(found):
            t, usec, counter = (float(m.group(1)) for m in found)  # type: ignore[union-attr]
            rows.append((t - offset, usec / 1e6, counter))
    return np.asarray(rows, dtype=float).reshape(-1, 3)


def _mavlink_rows(payloads: list[bytes], name: str, offset: float) -> np.ndarray:
    """The rows of :class:`VehicleLog` ``attitude`` / ``odometry`` / ``rangefinder`` /
    ``gnss``."""
    if name == "ODOMETRY":
        return _odometry_rows(payloads, offset)
    try:
        data = json.loads(b"[" + b",".join(payloads) + b"]")
    except ValueError:
        data = []
        for p in payloads:
            try:
                data.append(json.loads(p))
            except ValueError:
                continue
    rows: list[tuple[float, ...]] = []
    for d in data:
        t = d.get("t")
        if not isinstance(t, int | float):
            continue
        try:
            if name == "ATTITUDE":
                rows.append((t - offset, d["time_boot_ms"] / 1e3, float(d["yaw"]),
                             float(d.get("yawspeed") or 0.0)))
            elif name == "ODOMETRY":
                rows.append((t - offset, d["time_usec"] / 1e6, float(d["reset_counter"])))
            elif name == "GPS_RAW_INT":
                vel, cog = d["vel"], d["cog"]
                if d["fix_type"] >= 3 and vel != _UNKNOWN_U16 and cog != _UNKNOWN_U16:
                    course = math.radians(cog / 100.0)  # from north, clockwise
                    rows.append((t - offset, d["time_usec"] / 1e6,
                                 vel / 100.0 * math.cos(course), vel / 100.0 * math.sin(course)))
            elif 0 <= d["current_distance"] <= d["max_distance"] and d["max_distance"] > 0:
                rows.append((t - offset, d["time_boot_ms"] / 1e3,
                             d["current_distance"] / 100.0))
        except (KeyError, TypeError, ValueError):
            continue
    width = {"ATTITUDE": 4, "GPS_RAW_INT": 4}.get(name, 3)
    return np.asarray(rows, dtype=float).reshape(-1, width)


def read_flight_log(path: str | Path) -> FlightLog:
    """Read a flight log with a non-seeking reader (works on a truncated file). One pass over
    the records in file order, kept in one function: splitting the per-topic branches would
    add a call per record to the hot loop (tens of thousands per flight)."""
    path = Path(path)
    raw: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    spans: dict[str, dict[str, list[float]]] = defaultdict(dict)
    mavlink_ends: dict[str, dict[str, list[bytes]]] = defaultdict(dict)
    batched: dict[str, dict[str, list[bytes]]] = defaultdict(lambda: defaultdict(list))
    kept: dict[str, dict[str, list[bytes]]] = defaultdict(lambda: defaultdict(list))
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
                if name in _KEPT_MAVLINK:
                    kept[vid][name].append(payload)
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
            attitude=_mavlink_rows(kept[vid]["ATTITUDE"], "ATTITUDE", offset),
            odometry=_mavlink_rows(kept[vid]["ODOMETRY"], "ODOMETRY", offset),
            rangefinder=_mavlink_rows(kept[vid]["DISTANCE_SENSOR"], "DISTANCE_SENSOR", offset),
            gnss=_mavlink_rows(kept[vid]["GPS_RAW_INT"], "GPS_RAW_INT", offset),
        )
    return FlightLog(path=path, version=meta.get("version"), meta=meta, vehicles=vehicles,
                     events=events, operator=operator, plan=plan, truncated=truncated,
                     messages=n, mission_start=offset if starts else None)
