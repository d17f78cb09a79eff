"""Exit codes and last lines: 130 only with every vehicle confirmed down, no OK above a
violation; the end state's height on the ground named for what it is."""

from __future__ import annotations

from executor.analysis.verdict import Verdict, exit_code, status_line
from executor.flight.endstate import EndState
from executor.flight.options import FlightResult


def test_an_interrupt_exits_130_only_with_every_vehicle_down() -> None:
    down = FlightResult(ok=False, stage="landing", interrupted=1)
    assert exit_code(down, None) == 130
    up = FlightResult(ok=False, stage="landing", interrupted=3, airborne=["uav1", "uav2"])
    assert exit_code(up, None) == 1


def test_no_ok_above_a_violation() -> None:
    result = FlightResult(ok=True, stage="done", mission_started=True)
    violated = Verdict("verdict: VIOLATED, ρ = -0.1 m", False)
    code = exit_code(result, violated)
    assert code == 1
    assert status_line(result, code, "flight.mcap").startswith("[red]FAILED[/] (done)")
    ok = Verdict("verdict: SATISFIED, ρ = +0.2 m", True)
    assert status_line(result, exit_code(result, ok), "flight.mcap").startswith(
        "[green]OK[/] (done)")
    interrupted = FlightResult(ok=False, stage="mission", interrupted=1)
    assert "INTERRUPTED" in status_line(interrupted, exit_code(interrupted, None), "f.mcap")


def test_a_height_on_the_ground_is_named_the_estimates_drift() -> None:
    s = EndState("uav3", True, False, "OFFBOARD", "ON_GROUND", 0.70)
    assert s.safe
    assert "height estimate +0.70 m (drift on the ground)" in s.describe()
    assert "disarmed, on ground" in s.describe()
    air = EndState("uav3", True, True, "AUTO.LOITER", "IN_AIR", 2.0)
    assert "height 2.00 m" in air.describe() and not air.safe
