"""Message bodies of the flight log's JSON topics, shared with the live view, and the
Foxglove messages (pose, fix, log) built from them; the JSON encoding of every record."""

from __future__ import annotations

import json
import logging
import math
import time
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
    """The JSON Schema written for a JSON channel named ``name`` (:mod:`executor.log.schemas`:
    generated from the topic's model)."""
    from executor.log.schemas import json_schema as from_model

    return from_model(name)


# ---- message bodies shared by the flight log and the live view --------------------------------

def state_payload(state: Any, t: float) -> dict[str, Any]:
    """``/vehicles/<id>/state`` body: the vehicle state (mission ENU) at executor time ``t``."""
    payload = state.as_dict()
    payload.pop("link", None)  # on /vehicles/<id>/link at 1 Hz
    remaining = payload.pop("battery_remaining", None)  # a fraction in the vehicle layer
    payload["battery_remaining_pct"] = None if remaining is None else 100.0 * float(remaining)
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
