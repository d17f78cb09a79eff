"""The report after a flight (executor.cli.flight_report), shared by ``fly``, ``dry-run`` and
the agent mode: its lines in order, the last one the verdict, and the exit code."""

from __future__ import annotations

import ast
import io
from pathlib import Path
from types import SimpleNamespace

import pytest
from rich.console import Console

import executor.analysis.verdict as verdict_module
from executor.analysis.verdict import Verdict
from executor.cli.flight_report import report_flight
from executor.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from executor.flight.options import FlightResult

ROOT = Path(__file__).resolve().parents[2]
LOG = Path("/tmp/flight.mcap")


def _verdict(satisfied: bool | None, slip: str | None = None) -> Verdict:
    line = {True: "verdict: SATISFIED", False: "verdict: VIOLATED", None: "verdict: none"}
    return Verdict(line[satisfied], satisfied, SimpleNamespace(slip_note=lambda: slip))


def _report(monkeypatch, result: FlightResult, verdict: Verdict | None = None,
            **kw) -> tuple[int, list[str]]:
    analysed: list[Path | None] = []

    def fake_verdict(path: Path | None) -> Verdict:
        analysed.append(path)
        assert verdict is not None, "the log was analysed though no verdict was expected"
        return verdict

    monkeypatch.setattr(verdict_module, "flight_verdict", fake_verdict)
    out = io.StringIO()
    code = report_flight(Console(file=out, highlight=False, width=300), result, LOG, **kw)
    assert analysed == ([LOG] if verdict is not None else [])
    return code, out.getvalue().splitlines()


def _flown(**kw) -> FlightResult:
    return FlightResult(**{"ok": True, "stage": "done", "mission_started": True, **kw})


def test_a_satisfied_flight_is_ok_then_its_verdict(monkeypatch) -> None:
    code, lines = _report(monkeypatch, _flown(), _verdict(True))
    assert code == EXIT_OK
    assert lines == [f"OK (done); log: {LOG}", "verdict: SATISFIED"]


def test_problems_in_order_and_every_one_fails_the_flight(monkeypatch) -> None:
    called: list[str] = []

    def after() -> str:
        called.append("after")
        return "mocks not disarmed on the ground: uav2"

    result = _flown(ok=False, problems=["uav1: link silent"], lost=["uav3", "uav1"],
                    airborne=["uav2"])
    code, lines = _report(monkeypatch, result, _verdict(True), after=after,
                          lost={"uav3": "crashed", "uav1": "silent 2 s"},
                          dropped=["t4", "t7"])
    assert called == ["after"] and code == EXIT_FAILED
    assert lines == ["✗ uav1: link silent", "✗ uav3: crashed", "✗ uav1: silent 2 s",
                     "✗ mocks not disarmed on the ground: uav2",
                     "✗ not confirmed disarmed on the ground: uav2",
                     "✗ tasks dropped: t4, t7",
                     f"FAILED (done); log: {LOG}", "verdict: SATISFIED"]


def test_an_extra_problem_of_after_alone_turns_exit_0_into_1(monkeypatch) -> None:
    code, lines = _report(monkeypatch, _flown(), _verdict(True), after=lambda: "slipped")
    assert code == EXIT_FAILED and lines[-2:] == [f"FAILED (done); log: {LOG}",
                                                  "verdict: SATISFIED"]
    code, _ = _report(monkeypatch, _flown(), _verdict(True), after=lambda: None)
    assert code == EXIT_OK


def test_a_slipped_simulation_is_not_a_measurement(monkeypatch) -> None:
    code, lines = _report(monkeypatch, _flown(), _verdict(True, "not a measurement: slipped"),
                          log_error="ENOSPC")
    assert code == EXIT_FAILED
    assert lines == [f"FAILED (done); log: {LOG} (incomplete: it could not be written)",
                     "verdict: SATISFIED — not a measurement: slipped — the flight log could "
                     "not be written completely (ENOSPC)"]


def test_the_agent_mode_names_its_airborne_vehicles_its_own_way(monkeypatch) -> None:
    code, lines = _report(monkeypatch, _flown(ok=False, airborne=["uav1", "uav2"]),
                          _verdict(False),
                          airborne="no agent reported its vehicle on the ground")
    assert code == EXIT_FAILED
    assert lines[0] == "✗ no agent reported its vehicle on the ground: uav1, uav2"


def test_no_mission_no_verdict_and_an_interrupt_is_130(monkeypatch) -> None:
    result = FlightResult(ok=False, stage="preflight", interrupted=1)
    code, lines = _report(monkeypatch, result)
    assert code == EXIT_INTERRUPTED
    assert lines == [f"INTERRUPTED (preflight); log: {LOG}",
                     "verdict: none (the mission was not flown)"]


def test_preflight_only_prints_the_status_and_no_verdict(monkeypatch) -> None:
    code, lines = _report(monkeypatch, FlightResult(ok=True, stage="preflight"),
                          preflight_only=True)
    assert code == EXIT_OK and lines == [f"OK (preflight); log: {LOG}"]


def test_bad_input_is_refused_on_stderr_with_exit_2(monkeypatch, capsys) -> None:
    result = FlightResult(ok=False, stage="connect", bad_input=True,
                          problems=["uav1: port 14540 in use", "uav2: no such host"])
    code, lines = _report(monkeypatch, result, command="dry-run",
                          after=lambda: pytest.fail("after runs only for a flight"))
    assert code == EXIT_BAD_INPUT and lines == []
    assert capsys.readouterr().err.splitlines() == [
        "executor dry-run: refused: uav1: port 14540 in use",
        "executor dry-run: refused: uav2: no such host"]


def test_nothing_below_the_cli_imports_it() -> None:
    """The CLI is the top room: the agent mode's printing lives in executor/cli/, not in
    executor/agent/ (docs/architecture.md)."""
    offenders = []
    for path in (ROOT / "executor").rglob("*.py"):
        rel = path.relative_to(ROOT / "executor")
        if rel.parts[0] == "cli" or rel.name == "__main__.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            offenders += [f"{rel}: {n}" for n in names if n.startswith("executor.cli")]
    assert offenders == []
