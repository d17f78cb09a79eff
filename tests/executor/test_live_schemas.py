"""Every JSON channel of the live view (and the flight log) advertises a real JSON Schema:
each message validates against it, and a message missing a required field does not."""

from __future__ import annotations

import json
from typing import Any

import pytest

from executor.flight.flight import FlightEvent
from executor.live.view import FlightView, json_schema_data
from executor.log.schemas import MODELS
from tests.executor.test_live_view import _Collect, _ticks

_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def _errors(schema: dict[str, Any], value: Any, root: dict[str, Any], where: str = "$"
            ) -> list[str]:
    """A small JSON Schema check (type, required, properties, items, anyOf, $ref, minimum):
    the subset the models generate; enough to prove a message fits its schema."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return _errors(root["$defs"][name], value, root, where)
    if "anyOf" in schema:
        options = [_errors(s, value, root, where) for s in schema["anyOf"]]
        return [] if any(not o for o in options) else [f"{where}: matches no anyOf branch"]
    out: list[str] = []
    kind = schema.get("type")
    if kind == "number":
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    elif kind == "integer":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is not None:
        ok = isinstance(value, _TYPES[kind])
    else:
        ok = True
    if not ok:
        return [f"{where}: {type(value).__name__} is not {kind}"]
    if "minimum" in schema and isinstance(value, int | float) and value < schema["minimum"]:
        out.append(f"{where}: {value} < {schema['minimum']}")
    if isinstance(value, dict):
        for name in schema.get("required", []):
            if name not in value:
                out.append(f"{where}: '{name}' missing")
        for name, sub in schema.get("properties", {}).items():
            if name in value:
                out += _errors(sub, value[name], root, f"{where}.{name}")
    if isinstance(value, list) and "items" in schema:
        for i, item in enumerate(value):
            out += _errors(schema["items"], item, root, f"{where}[{i}]")
    return out


@pytest.fixture(scope="module")
def records(turbine_plan) -> list:
    sink = _Collect()
    view = FlightView(turbine_plan, [sink], wants=lambda topic: True)
    view.on_event(FlightEvent(0.5, "mode", "uav1: OFFBOARD armed", "info", "uav1", {}))
    for tick in _ticks(turbine_plan):
        view.on_tick(tick)
    view.on_event(FlightEvent(9.0, "replan", "uav2 replanned", "warning", "uav2",
                              {"deviation": 1.2}))
    for rec in view.plan_records({"version": 1, "mission": turbine_plan.mission.name}):
        sink(rec)
    # the plan's own channels (/stlfleet/mission, /stlfleet/plan, trajectories) carry
    # planning.plan_io's schemas; these are the executor's
    return [r for r in sink.records if r.schema and isinstance(r.payload, dict)
            and r.schema in MODELS]


def test_every_json_channel_has_a_real_schema_its_messages_fit(records) -> None:
    topics = {}
    for rec in records:
        schema = json.loads(json_schema_data(rec.topic, rec.schema))
        assert schema.get("title") == rec.schema or rec.schema in json.dumps(schema)
        assert schema.get("properties"), f"{rec.topic}: {rec.schema} names no fields"
        body = json.loads(json.dumps(rec.payload, default=float))
        assert _errors(schema, body, schema) == [], (rec.topic, _errors(schema, body, schema))
        topics[rec.topic] = (schema, body)
    for needed in ("/vehicles/uav1/state", "/vehicles/uav1/setpoint", "/flight/events",
                   "/flight/robustness", "/flight/tasks", "/vehicles/uav1/tracking"):
        assert needed in topics, sorted(topics)


def test_a_message_missing_a_required_field_is_rejected(records) -> None:
    checked = 0
    for rec in records:
        schema = json.loads(json_schema_data(rec.topic, rec.schema))
        required = schema.get("required") or []
        if not required:
            continue
        body = json.loads(json.dumps(rec.payload, default=float))
        body.pop(required[0])
        assert _errors(schema, body, schema), (rec.topic, required[0])
        checked += 1
    assert checked >= 6


def test_robustness_is_published_only_once_something_is_evaluated(records) -> None:
    rob = [r.payload for r in records if r.topic == "/flight/robustness"]
    assert rob and all(d["k"] >= 0 and d["t"] is not None for d in rob)


def test_battery_in_percent_on_the_state_topic(records) -> None:
    states = [r.payload for r in records if r.topic == "/vehicles/uav1/state"]
    assert states and all("battery_remaining" not in d and "battery_remaining_pct" in d
                          for d in states)
