"""The live view renders every column from a flight's state, before and during streaming."""

from __future__ import annotations

import io

from fly_support import mission_on_ports, out_and_back_plan
from ports import free_block
from rich.console import Console

from executor.flight.flight import Flight, FlightEvent
from executor.live.tui import FlightView, PlainReporter, next_task


def test_view_renders_without_vehicles_connected() -> None:
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    flight = Flight(plan)
    try:
        out = io.StringIO()
        console = Console(file=out, width=140, force_terminal=False)
        view = FlightView(flight, console=console)
        view(FlightEvent(0.0, "x", "uav1: hello", "warning", "uav1"))
        console.print(view.render())
        text = out.getvalue()
        for word in ("uav1", "uav2", "uav3", "mode", "height", "control", "battery", "link",
                     "next task",
                     "uav1: hello", "mission t"):
            assert word in text
    finally:
        flight.close()


def test_next_task_and_plain_reporter() -> None:
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    assert next_task(plan, "uav1", 3.0).startswith("out")
    assert next_task(plan, "uav1", 8.0) == "home"
    out = io.StringIO()
    PlainReporter(Console(file=out))(FlightEvent(1.5, "mode", "uav2: OFFBOARD armed"))
    assert "uav2: OFFBOARD armed" in out.getvalue()
