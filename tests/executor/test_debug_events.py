"""Events of level ``debug`` (e.g. every further fence-ceiling move on PX4) are for the flight
log: the plain reporter and the live view do not show them, the others they show."""

from __future__ import annotations

import io

from rich.console import Console

from executor.flight.events import FlightEvent
from executor.live.tui import FlightView, PlainReporter


def test_debug_events_are_not_shown_the_others_are() -> None:
    out = io.StringIO()
    reporter = PlainReporter(Console(file=out, width=200, highlight=False))
    reporter(FlightEvent(1.0, "fence_ceiling", "uav1: first move", "info", "uav1"))
    reporter(FlightEvent(2.0, "fence_ceiling", "uav1: second move", "debug", "uav1"))
    reporter(FlightEvent(3.0, "hold", "holding uav1", "warning", "uav1"))
    text = out.getvalue()
    assert "first move" in text and "holding uav1" in text
    assert "second move" not in text
    view = FlightView(flight=None, console=Console(file=io.StringIO()))
    view(FlightEvent(2.0, "fence_ceiling", "uav1: second move", "debug", "uav1"))
    view(FlightEvent(3.0, "hold", "holding uav1", "warning", "uav1"))
    assert [e.text for e in view.events] == ["holding uav1"]
