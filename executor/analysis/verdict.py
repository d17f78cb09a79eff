"""The verdict of the flight just flown, and the exit code of ``fly`` / ``dry-run`` (contract K6).

After every flight the log just written is analysed
(:func:`executor.analysis.analysis.analyze_file`:
exact STL robustness of the flown tracks) and one line says SATISFIED / VIOLATED / TRUNCATED
with ρ and what failed. Exit codes (README): 0 a satisfied flight; 1 a flight that does not
satisfy its specification, a vehicle lost, a task dropped, a flight that stopped (preflight,
abort) or a vehicle not confirmed disarmed on the ground (after an interrupt too); 2 bad input
(the plan gate, a link that cannot be opened); 130 after an interrupt, only when every vehicle
was confirmed disarmed on the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from executor.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK


@dataclass
class Verdict:
    """``satisfied`` None: no verdict (nothing of the mission was flown, or no log)."""

    line: str
    satisfied: bool | None
    analysis: Any = None
    failing: list[str] = field(default_factory=list)


def _rho(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:+.3f} m"


def flight_verdict(log_path: str | Path | None) -> Verdict:
    """Analyse the flight log at ``log_path``; the verdict line and the analysis."""
    if log_path is None:
        return Verdict("verdict: none (no flight log was written)", None)
    from executor.analysis.analysis import AnalysisError, analyze_file

    try:
        a = analyze_file(log_path)
    except AnalysisError as exc:
        return Verdict(f"verdict: none ({exc})", None)
    except Exception as exc:  # noqa: BLE001 - the verdict must never hide the flight's outcome
        return Verdict(f"verdict: none (the flight log could not be analysed: "
                       f"{type(exc).__name__}: {exc})", None)
    failing = [s.name for s in a.specs if not s.flown > 0]
    undone = sorted({t.task_id if t.side_id is None else t.side_id for t in a.tasks
                     if not t.done})
    done = sum(1 for t in a.tasks if t.done)
    head = "SATISFIED" if a.satisfied else "VIOLATED"
    interrupted = getattr(a, "interrupted_at", None)
    if interrupted is not None:
        head = (f"INTERRUPTED at t = {interrupted:.2f} s of {a.mission.horizon:.2f} s "
                f"(evaluated up to it)")
    elif a.truncated:
        head = f"TRUNCATED after {a.horizon_flown:.2f} s of {a.mission.horizon:.2f} s"
    so_far = " so far" if interrupted is not None else ""
    text = (f"verdict: {head}, ρ{so_far} = {_rho(a.robustness)} (planned "
            f"{_rho(a.planned_robustness)}), {done}/{len(a.tasks)} tasks done")
    if failing:
        shown = ", ".join(failing[:6]) + (f" and {len(failing) - 6} more"
                                          if len(failing) > 6 else "")
        text += f"; failing: {shown}"
    if undone:
        text += f"; not done: {', '.join(undone)}"
    satisfied = None if interrupted is not None else bool(a.satisfied)
    return Verdict(text, satisfied, a, failing)


def dropped_tasks(events: list[Any]) -> list[str]:
    """Task units reported dropped during the flight (monitor events ``tasks_dropped``)."""
    out: list[str] = []
    for e in events:
        if getattr(e, "kind", None) == "tasks_dropped":
            for t in (getattr(e, "fields", {}) or {}).get("tasks", []) or []:
                if t not in out:
                    out.append(str(t))
    return out


def exit_code(result: Any, verdict: Verdict | None, *, preflight_only: bool = False,
              dropped: list[str] | None = None) -> int:
    """K6: 2 bad input; 130 interrupted with every vehicle confirmed disarmed on the ground
    (1 when one was not); 0 only for a satisfied flight; else 1."""
    if getattr(result, "bad_input", False):
        return EXIT_BAD_INPUT
    if getattr(result, "interrupted", 0):
        return EXIT_FAILED if getattr(result, "airborne", None) else EXIT_INTERRUPTED
    if preflight_only:
        return EXIT_OK if result.ok else EXIT_FAILED
    if not result.ok or result.lost or getattr(result, "airborne", None) or dropped:
        return EXIT_FAILED
    if verdict is None or verdict.satisfied is not True:
        return EXIT_FAILED
    return EXIT_OK


def status_line(result: Any, code: int, log_path: Any, log_error: str | None = None) -> str:
    """The line above the verdict: OK only for exit 0 (never above a violation)."""
    status = "[green]OK[/]" if code == EXIT_OK else (
        "[yellow]INTERRUPTED[/]" if getattr(result, "interrupted", 0) else "[red]FAILED[/]")
    return (f"{status} ({result.stage}); log: {log_path}"
            + (" (incomplete: it could not be written)" if log_error else ""))
