"""The report after a flight, for ``fly`` and ``dry-run`` with or without ``--agents``.

In order: one ``✗`` line per problem (the flight's, each lost vehicle with why, what the
caller's ``after`` hook adds, the vehicles not known to be down, the dropped tasks), the status
line (OK only for exit 0) and, last, the verdict of the log just written. The exit code is the
README's (:func:`executor.analysis.verdict.exit_code`); an extra problem of ``after`` or a
simulation that slipped never leaves it at 0. A flight refused as bad input prints its reasons
on stderr instead, exit 2.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from executor.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK

#: the airborne line of a flight flown by this station (the agent mode says its own)
NOT_DISARMED = "not confirmed disarmed on the ground"


def report_flight(console: Any, result: Any, log_path: Path | None, *,
                  after: Callable[[], str | None] | None = None,
                  lost: Mapping[str, str] | None = None,
                  airborne: str = NOT_DISARMED,
                  dropped: Sequence[str] = (),
                  log_error: str | None = None,
                  preflight_only: bool = False,
                  command: str = "fly") -> int:
    """Print the outcome of ``result`` (a :class:`executor.flight.options.FlightResult`) on
    the rich ``console``; the exit code.

    ``after()`` runs after the problem lines and before the rest (a dry run reports its mocks'
    end states there) and may return one more problem. ``lost``: why each lost vehicle was
    lost; ``airborne``: how the line naming the vehicles not known to be on the ground
    begins; ``dropped``: the task units dropped in flight; ``log_error``: why the flight log is
    incomplete; ``preflight_only``: the checks alone were run (no verdict)."""
    from executor.analysis.verdict import exit_code, flight_verdict, status_line

    if result.bad_input:
        for p in result.problems:
            print(f"executor {command}: refused: {p}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for p in result.problems:
        console.print(f"[bold red]✗[/] {p}")
    for vid, why in (lost or {}).items():
        console.print(f"[bold red]✗[/] {vid}: {why}")
    extra = after() if after is not None else None
    if extra:
        console.print(f"[bold red]✗[/] {extra}")
    if result.airborne:
        console.print(f"[bold red]✗[/] {airborne}: {', '.join(result.airborne)}")
    if dropped:
        console.print(f"[bold red]✗[/] tasks dropped: {', '.join(dropped)}")
    verdict = None
    if not preflight_only and result.mission_started:
        with console.status("analysing the flight log…"):
            verdict = flight_verdict(log_path)
    # a simulation that slipped is not a measurement: never exit 0 on it
    note = verdict.analysis.slip_note() if verdict is not None and \
        verdict.analysis is not None else None
    if note:
        extra = extra or "the simulation slipped"
    code = exit_code(result, verdict, preflight_only=preflight_only, dropped=list(dropped))
    if extra and code == EXIT_OK:
        code = EXIT_FAILED
    # the status (OK only for exit 0), then the verdict: the last line printed
    console.print(status_line(result, code, log_path, log_error))
    if not preflight_only:
        if verdict is not None:
            style = {True: "green", False: "red", None: "yellow"}[verdict.satisfied]
            line = verdict.line
            if note:
                line += f" — {note}"
                style = "red"
            if log_error:
                line += f" — the flight log could not be written completely ({log_error})"
            console.print(f"[{style}]{line}[/]")
        else:
            console.print("[yellow]verdict: none (the mission was not flown)[/]")
    return code
