"""Live view of a flight in Foxglove, and the derived topics every flight log carries.

Wiring (``executor fly`` / ``dry-run`` / ``demo``), next to the monitor's::

    add_live_arguments(parser)                    # --foxglove [HOST:]PORT
    live = attach_from_args(flight, plan, args)   # before flight.run(); InputError -> exit 2
    try:
        result = flight.run()
    finally:
        live.close()

:func:`attach_from_args` always attaches a :class:`executor.live.view.FlightView` that writes
the derived topics (tracking, robustness so far, tasks served, trails and replanned segments:
see :mod:`executor.live.view`) into the flight log, so a recorded flight plays back in the
shipped layout (``docs/foxglove-layout.json``); with ``--foxglove`` it also starts the
foxglove-sdk WebSocket server (:mod:`executor.live.server`) and publishes live the same
channels, schemas and bodies as the flight log, plus those the log records itself (state,
pose, setpoint, fix, link, the drag feed-forward estimate, events as ``foxglove.Log``, the
plan channels and its scene).

Everything runs on the flight's hook thread
(:meth:`executor.flight.flight.Flight.add_tick_callback`)
and event thread (:meth:`~executor.flight.flight.Flight.add_event_callback`), never on the
streamer's:
publishing never delays a setpoint (``bench/analyze_bench.py --live`` measures the per-tick
cost). A client connecting mid-flight is sent the latched records (plan, scene, trails) at
once.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import time
from collections.abc import Callable
from typing import Any

from executor.live.view import (
    DRAG_SCHEMA,
    ROBUSTNESS_SCHEMA,
    ROBUSTNESS_TOPIC,
    SCENE_TOPIC,
    TASKS_SCHEMA,
    TASKS_TOPIC,
    TRACKING_SCHEMA,
    FlightView,
    Record,
    tracking_topic,
)

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"


def foxglove_endpoint(text: str) -> tuple[str, int]:
    """An argparse type: ``PORT``, ``:PORT``, ``HOST:PORT`` or ``[IPv6]:PORT`` -> (host, port);
    the host defaults to the loopback, port 0 picks a free one."""
    text = text.strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = "", text
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: {host!r} is not an IPv6 address"
                                             ) from None
    elif ":" in host:
        raise argparse.ArgumentTypeError(f"{text!r}: write an IPv6 host as [ADDRESS]:PORT")
    try:
        port = int(port_text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {port_text!r} is not a port number"
                                         ) from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: port {port} is not in 0-65535")
    return (host or DEFAULT_HOST), port


def add_live_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("live view")
    group.add_argument(
        "--foxglove", metavar="[HOST:]PORT", type=foxglove_endpoint, default=None,
        help="serve the flight live to Foxglove over WebSocket on HOST:PORT (host default "
             f"{DEFAULT_HOST}, port 0 picks a free one and prints it); open "
             "ws://HOST:PORT in Foxglove with the layout docs/foxglove-layout.json")


class LogSink:
    """Writes the derived records (not the mirrors) into the flight log."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer

    def __call__(self, rec: Record) -> None:
        if rec.mirror:
            return
        if rec.is_json:
            self.writer.write_json(rec.topic, rec.schema, rec.payload, rec.ns)
        else:
            self.writer.write_proto(rec.topic, rec.payload, rec.ns)


class LiveView:
    """A flight's live view: :attr:`view` (the records), :attr:`server` (None without
    ``--foxglove``). :meth:`close` stops the server (idempotent)."""

    def __init__(self, view: FlightView, server: Any | None) -> None:
        self.view = view
        self.server = server

    @property
    def port(self) -> int | None:
        return None if self.server is None else self.server.port

    @property
    def url(self) -> str | None:
        return None if self.server is None else self.server.url

    def close(self) -> None:
        server, self.server = self.server, None
        if server is not None:
            server.close()


def advertised_records(mission: Any, drag: bool = True) -> list[Record]:
    """One empty record per topic the live server publishes (to advertise the channels at
    once, with their schemas); ``drag``: the flight estimates the drag feed-forward
    (``/vehicles/<id>/drag``)."""
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
    from foxglove_schemas_protobuf.Log_pb2 import Log
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from planning.plan_io import MISSION_TOPIC, PLAN_TOPIC, TRAJECTORY_PREFIX
    from planning.plan_io import SCENE_TOPIC as PLAN_SCENE_TOPIC

    recs = [Record("/flight/meta", {}, 0, "stlfleet.FlightMeta", True),
            Record(MISSION_TOPIC, {}, 0, "stlfleet.Mission", True),
            Record(PLAN_TOPIC, {}, 0, "stlfleet.Plan", True),
            Record(PLAN_SCENE_TOPIC, SceneUpdate(), 0, None, True),
            Record("/flight/events", {}, 0, "stlfleet.Event", True),
            Record("/events", Log(), 0, None, True),
            Record(SCENE_TOPIC, SceneUpdate(), 0),
            Record(ROBUSTNESS_TOPIC, {}, 0, ROBUSTNESS_SCHEMA),
            Record(TASKS_TOPIC, {}, 0, TASKS_SCHEMA)]
    for vid in mission.vehicle_ids:
        recs += [Record(TRAJECTORY_PREFIX + vid, {}, 0, "stlfleet.Trajectory", True),
                 Record(f"/vehicles/{vid}/state", {}, 0, "stlfleet.VehicleState", True),
                 Record(f"/vehicles/{vid}/pose", PoseInFrame(), 0, None, True),
                 Record(f"/vehicles/{vid}/setpoint", {}, 0, "stlfleet.Setpoint", True),
                 Record(f"/vehicles/{vid}/fix", LocationFix(), 0, None, True),
                 Record(f"/vehicles/{vid}/link", {}, 0, "stlfleet.LinkHealth", True),
                 Record(tracking_topic(vid), {}, 0, TRACKING_SCHEMA)]
        if drag:
            recs.append(Record(f"/vehicles/{vid}/drag", {}, 0, DRAG_SCHEMA, True))
    return recs


def live_topics(mission: Any) -> set[str]:
    """Every topic the live server publishes for ``mission``."""
    return {r.topic for r in advertised_records(mission)}


def attach(flight: Any, plan: Any, *, server: Any | None = None,
           record: bool = True) -> LiveView:
    """Attach a live view to ``flight`` (before ``flight.run()``): derived topics into its log
    (``record``), everything to ``server`` (a :class:`executor.live.server.FoxgloveServer`)."""
    sinks: list[Callable[[Record], None]] = []
    writer = getattr(flight, "log", None)
    if record and writer is not None:
        sinks.append(LogSink(writer))
        if getattr(writer, "on_error", "absent") is None:  # the log's failure: one event
            writer.on_error = lambda text: flight.event("log_error", text, level="error")
    segments = getattr(flight, "mission_segments", None)
    drag_of = getattr(flight, "drag_estimates", None)
    drag = bool(getattr(flight, "drag", None)) and callable(drag_of)
    view = FlightView(plan, sinks,
                      wants=server.wants if server is not None else None,
                      segment_of=(lambda vid: segments.get(vid)) if segments is not None
                      else None,
                      drag_of=drag_of if drag else None)
    if server is not None:
        server.advertise(advertised_records(plan.mission, drag=drag))
        server.latched = view.latched
        view.sinks.append(server)
        clock = getattr(flight, "clock", None)
        meta = {"version": 1, "mission": plan.mission.name,
                "vehicles": list(plan.mission.vehicle_ids), "ts": plan.mission.ts,
                "speedup": getattr(clock, "speedup", 1.0), "start_time_ns": time.time_ns(),
                "live": True}
        for rec in view.plan_records(meta):
            server(rec)
    flight.add_tick_callback(view.on_tick)
    flight.add_event_callback(view.on_event)
    return LiveView(view, server)


def attach_from_args(flight: Any, plan: Any, args: argparse.Namespace,
                     say: Callable[[str], None] | None = None) -> LiveView:
    """:func:`attach` with ``--foxglove`` from ``args`` (absent: no server, the log still gets
    the derived topics). A server that cannot listen raises
    :class:`executor.errors.InputError` (one line naming ``--foxglove``: exit 2). ``say``
    prints the URL (default: ``print``)."""
    from executor.errors import InputError
    from executor.live.server import FoxgloveServer, LiveServerError

    endpoint = getattr(args, "foxglove", None)
    server = None
    if endpoint is not None:
        host, port = endpoint
        try:
            server = FoxgloveServer(host, port, name=f"stlfleet {plan.mission.name}")
        except LiveServerError as exc:
            raise InputError(f"--foxglove {host}:{port}: {exc}") from None
        (say or print)(f"Foxglove live view: {server.url} (open it in Foxglove; layout "
                       f"docs/foxglove-layout.json)")
    live = attach(flight, plan, server=server)
    if server is not None:
        try:
            flight.event("live", f"Foxglove live view on {server.url}", url=server.url)
        except Exception:  # noqa: BLE001 - a flight without events (tests)
            log.debug("no flight event for the live view", exc_info=True)
    return live


__all__ = ["add_live_arguments", "attach", "attach_from_args", "foxglove_endpoint",
           "LiveView", "LogSink", "advertised_records", "live_topics"]
