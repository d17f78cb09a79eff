"""``fly --agents`` reports as ``fly`` does (executor.cli.agent_mode → flight_report): each lost
vehicle with why, the tasks dropped in flight, a flight log that could not be written
completely; each fails the flight."""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

import executor.agent.station as station
import executor.analysis.verdict as verdict_module
import executor.cli.agent_mode as agent_mode
from executor.analysis.verdict import Verdict
from executor.errors import EXIT_FAILED
from executor.flight.events import FlightEvent
from executor.flight.options import FlightResult


class _Station:
    """What fly_agents uses of a GroundStation: a flight that lost uav2 and dropped a task."""

    def __init__(self, plan, bus, *, log_path, options, notify, session_key) -> None:
        self.log = SimpleNamespace(error="disk full", path=log_path)
        self.lost = {"uav2": "no status from its agent for 3.0 s"}
        self.events = [FlightEvent(5.0, "tasks_dropped", "dropped T4", "warning", None,
                                   {"tasks": ["T4"]})]
        self.closed = False

    def run(self) -> FlightResult:
        return FlightResult(ok=False, stage="done", lost=["uav2"], mission_started=True)

    def close(self) -> None:
        self.closed = True


def test_agent_mode_reports_losses_dropped_tasks_and_log_errors(monkeypatch, tmp_path: Path,
                                                                 capsys) -> None:
    monkeypatch.setattr(agent_mode, "GroundStation", _Station)
    bus = SimpleNamespace(close=lambda: None)
    monkeypatch.setattr(agent_mode, "open_agent_bus", lambda *a, **k: bus)
    monkeypatch.setattr(station, "status_line", lambda gs: "")
    monkeypatch.setattr(verdict_module, "flight_verdict", lambda path: Verdict(
        "verdict: VIOLATED", False, SimpleNamespace(slip_note=lambda: None)))
    plan = SimpleNamespace(mission=SimpleNamespace(name="wind_turbine"))
    args = argparse.Namespace(speedup=1.0, no_monitor=True, session_key=None)
    code = agent_mode.fly_agents(plan, args, log_path=tmp_path / "flight.mcap",
                                 session="0123456789abcdef", endpoint=None, show_every=60.0)
    out = capsys.readouterr().out
    assert code == EXIT_FAILED
    assert "uav2: no status from its agent for 3.0 s" in out
    assert "tasks dropped: T4" in out
    assert "disk full" in out
    assert out.strip().splitlines()[-1].startswith("verdict: VIOLATED")
