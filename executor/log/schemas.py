"""JSON Schemas of the JSON topics (flight log and live view), generated from pydantic models.

Each model names the fields its topic always carries (required) with their JSON types; more
fields may follow (``additionalProperties`` true: a reader ignores what it does not know, as
on the bus). :func:`json_schema` is what the flight log writes for a channel and what the
Foxglove server advertises, so a client can check every message. Units: metres, seconds,
radians, mission ENU unless a field says NED; ``battery_remaining_pct`` in percent (0–100),
as ``remaining_pct`` on the bus.
"""

from __future__ import annotations

import functools
import json
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

Num = float | None
Vec = list[float | None] | None


class _Topic(BaseModel):
    model_config = ConfigDict(extra="allow")


class VehicleState(_Topic):
    """``/vehicles/<id>/state``: the vehicle's state in mission ENU at executor time ``t``."""

    t: float
    vehicle_id: str
    position: Vec = Field(description="m, mission ENU; null before the frame origin is known")
    velocity: Vec = Field(description="m/s, mission ENU")
    position_ned: Vec
    velocity_ned: Vec
    roll: Num
    pitch: Num
    yaw: Num = Field(description="rad, ENU (0 along +x, counter-clockwise)")
    mode: str
    armed: bool
    offboard: bool
    landed: str
    battery_voltage: Num = Field(description="V")
    battery_remaining_pct: Num = Field(description="remaining charge, percent 0-100")
    estimator_ok: bool | None


class Setpoint(_Topic):
    """``/vehicles/<id>/setpoint``: a setpoint as streamed (ENU reference, and NED as sent)."""

    tick: int
    t: float
    phase: str
    p: list[float | None]
    v: list[float | None]
    a: list[float | None]
    yaw: Num
    yaw_rate: Num
    ned: list[float | None] | None


class DragEstimate(_Topic):
    """``/vehicles/<id>/drag``: the drag feed-forward estimate (k 1/s, residual lag s)."""

    t: float
    k: float
    lag: Num
    samples: int


class Event(_Topic):
    """``/flight/events``: one flight event."""

    t: Num
    kind: str
    level: str
    vehicle: str | None
    text: str


class LinkHealth(_Topic):
    """``/vehicles/<id>/link``: link statistics (1 Hz)."""

    t: Num
    connected: bool | None
    heartbeat_age: Num
    loss: Num
    latency_ms: Num


class Command(_Topic):
    """``/vehicles/<id>/command``: one command and its outcome."""

    t: Num
    command: str
    params: list[float | None]
    result: str | None
    attempts: int


class OperatorAction(_Topic):
    """``/operator``: an operator action (an interrupt)."""

    t: Num
    action: str


class FlightMeta(_Topic):
    """``/flight/meta``: once, the flight's description."""

    version: int


class StreamStats(_Topic):
    """``/flight/stats``: the setpoint streamer's figures at the end."""


class Tracking(_Topic):
    """``/vehicles/<id>/tracking``: position against the setpoint streamed for its time."""

    t: Num = Field(description="s, mission time; null before the mission starts")
    clock: float = Field(description="s, executor clock of the position sample")
    phase: str
    error: float = Field(description="m, |p - p_setpoint|")
    error_horizontal: float
    error_vertical: float
    heading_error_deg: Num


class SpecValue(BaseModel):
    name: str
    value: Num


class Robustness(_Topic):
    """``/flight/robustness``: exact robustness so far, overall, per category, per spec."""

    k: int = Field(ge=0, description="last mission sample evaluated")
    t: float = Field(description="s, mission time of sample k")
    overall: Num
    specs: list[SpecValue]


class TaskRow(BaseModel):
    model_config = ConfigDict(extra="allow")

    unit: str
    done: bool


class Tasks(_Topic):
    """``/flight/tasks``: the task units served so far."""

    t: Num
    served: int
    units: int
    tasks: list[TaskRow]


MODELS: dict[str, type[BaseModel]] = {
    f"stlfleet.{cls.__name__}": cls
    for cls in (VehicleState, Setpoint, DragEstimate, Event, LinkHealth, Command,
                OperatorAction, FlightMeta, StreamStats, Tracking, Robustness, Tasks)
}


@functools.cache
def schema_dict(name: str) -> dict[str, Any]:
    """The JSON Schema of the topic schema ``name`` (``stlfleet.VehicleState`` …); a name
    without a model gets an object schema that only names it."""
    model = MODELS.get(name)
    if model is None:
        return {"type": "object", "title": name}
    schema = model.model_json_schema()
    schema["title"] = name
    return schema


def json_schema(name: str) -> bytes:
    """:func:`schema_dict` as the bytes of a channel's schema."""
    return json.dumps(schema_dict(name)).encode()
