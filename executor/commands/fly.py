"""``executor fly plan.mcap``: fly a plan with real (or simulated) PX4/ArduPilot vehicles.

Before anything is opened: the plan file, ``--connect`` overrides, every option's range and the
``--log`` path are checked, and the plan gate (:mod:`executor.plan_gate`) refuses a plan that is
not feasible, not finite, not increasing in time, outside the workspace or faster than the
mission's limits (one line per reason, exit 2). Then every vehicle's link is opened (a port in
use, an unresolvable host: one line, exit 2), every vehicle checked (heartbeat, position
estimate, inside its home box up to ``home_tolerance``, battery, link; its own limits where the
driver reads them), taken to the plan's first samples, flown on one mission clock, settled at
home, landed and confirmed disarmed. ``--dry-run`` stops after the checks.

Ctrl-C: hold then land; twice: land now; three times: exit, naming what is still airborne.
The flight ends with the analysis verdict of the log just written; the exit code is the README's
(0 satisfied, 1 violated / lost / dropped, 2 bad input, 130 interrupted).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from executor.options import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    InputError,
    float_in,
    output_file,
    percent,
    positive_float,
)

NAME = "fly"
HELP = "fly a plan (plan.mcap) with the mission's vehicles"

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "BadInput",
           "add_flight_arguments", "check_plan", "fly", "load_plan", "resolve_log_path"]

MAX_SPEEDUP = 100.0
speedup_type = float_in(0.0, MAX_SPEEDUP, lo_open=True)


class BadInput(ValueError):
    """One line naming the file or option and the field."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("plan", help="plan file (plan.mcap, from `executor plan`)")
    add_flight_arguments(p)
    p.add_argument("--connect", action="append", default=[], metavar="ID=URL",
                   help="override a vehicle's URL (udpin://, udpout://, tcp://, serial://)")
    p.add_argument("--dry-run", action="store_true",
                   help="connect and run the preflight checks, stop before arming")


def add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared with ``executor dry-run``."""
    p.add_argument("--log", metavar="PATH",
                   help="flight log file, or a folder for flight-<time>.mcap "
                        "(default ./flight-<time>.mcap)")
    p.add_argument("--no-tui", action="store_true", help="no live view, events as lines")
    p.add_argument("--speedup", type=speedup_type, default=1.0, metavar="K",
                   help="simulation only: run the executor's clock K times faster (the "
                        f"vehicles' simulated time must run at the same K; 0 < K <= "
                        f"{MAX_SPEEDUP:g})")
    p.add_argument("--min-battery", type=percent, default=30.0, metavar="PERCENT",
                   help="refuse to start below this remaining charge, 0-100 (default 30)")
    p.add_argument("--connect-timeout", type=positive_float, default=15.0, metavar="S",
                   help="seconds to wait for each vehicle's heartbeat and position origin "
                        "(default 15)")
    p.add_argument("--max-loss", type=percent, default=10.0, metavar="PERCENT",
                   help="refuse to start on a link losing more packets, 0-100 (default 10)")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="fly a plan the planner did not mark feasible (logged as a warning)")
    p.add_argument("--no-monitor", action="store_true",
                   help="fly the plan as planned: no status bus, no monitor, no replanning")
    from executor.monitor import add_monitor_arguments

    add_monitor_arguments(p)


def load_plan(path: str) -> Any:
    """Read and validate a plan file; raises :class:`BadInput` (one line) on bad input."""
    from executor.options import input_file

    try:
        input_file(path, "cannot read")
    except InputError as exc:
        raise BadInput(str(exc)) from None
    try:
        from planning import plan_io
    except ImportError as exc:
        raise BadInput(f"{path}: cannot read plans: planning.plan_io missing ({exc})") from None
    try:
        return plan_io.read_plan(path)
    except (OSError, ValueError, KeyError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BadInput(text if text.startswith(str(path)) else f"{path}: {text}") from None


def parse_connect(items: list[str], plan: Any) -> dict[str, str]:
    from vehicles.link import LinkError, parse_url

    known = plan.mission.vehicle_ids
    urls: dict[str, str] = {}
    for item in items:
        vid, sep, url = item.partition("=")
        vid = vid.strip()
        if not sep or not vid or not url:
            raise BadInput(f"--connect: expected ID=URL, not {item!r}")
        if vid not in known:
            raise BadInput(f"--connect: unknown vehicle {vid!r} (the plan has "
                           f"{', '.join(known)})")
        try:
            parse_url(url)
        except (LinkError, ValueError) as exc:
            raise BadInput(f"--connect {vid}: {exc}") from None
        urls[vid] = url
    return urls


def check_plan(plan: Any, source: str, urls: dict[str, str]) -> None:
    """Every vehicle has a trajectory and a usable URL."""
    from vehicles.link import LinkError, parse_url

    for i, v in enumerate(plan.mission.vehicles):
        if v.id not in plan.trajectories:
            raise BadInput(f"{source}: trajectories: no trajectory for vehicle {v.id!r}")
        traj = plan.trajectories[v.id]
        if len(traj.t) < 1:
            raise BadInput(f"{source}: trajectories.{v.id}: empty")
        if v.id not in urls:
            try:
                parse_url(v.url)
            except (LinkError, ValueError) as exc:
                raise BadInput(f"{source}: mission.vehicles[{i}].url: {exc}") from None


def gate_plan(plan: Any, source: str, allow_infeasible: bool) -> list[str]:
    """The plan gate; raises :class:`GateRefused` with one line per reason."""
    from executor.plan_gate import check_plan as gate

    result = gate(plan, allow_infeasible=allow_infeasible)
    if result.problems:
        raise GateRefused([f"{source}: {p}" for p in result.lines()])
    return result.warnings


class GateRefused(ValueError):
    """The plan gate refused the plan: ``lines`` one per reason."""

    def __init__(self, lines: list[str]) -> None:
        self.lines = lines
        super().__init__("; ".join(lines))


def resolve_log_path(option: str | None) -> Path:
    """``--log``: a file to write (checked, not created), or an existing folder for the default
    name inside it; raises :class:`BadInput` before anything is connected."""
    from executor.flightlog import default_log_path

    if option is None:
        path = default_log_path()
    else:
        path = Path(option)
        if path.is_dir():
            path = default_log_path(path)
    if path.exists() and not path.is_file():
        raise BadInput(f"--log: {path}: not a regular file")
    try:
        return output_file(path, "--log")
    except InputError as exc:
        raise BadInput(str(exc)) from None


def _url_source(plan: Any, urls: dict[str, str], vid: str) -> str:
    if vid in urls:
        return f"--connect {vid}"
    index = plan.mission.vehicle_ids.index(vid)
    return f"mission.vehicles[{index}].url"


def fly(plan: Any, args: argparse.Namespace, urls: dict[str, str] | None = None,
        preflight_only: bool = False, *, log_path: Path | None = None,
        warnings: list[str] | None = None, url_source: str | None = None,
        after: Any = None) -> int:
    """Fly ``plan`` with the options of ``args``; prints the verdict; returns the exit code.

    ``after(result, flight)`` runs after the flight, before the verdict (the dry run asks its
    mocks for their end state there) and may return an extra problem line.
    """
    from rich.console import Console

    from executor.flight import Flight, FlightAborted, FlightOptions
    from executor.tui import FlightView, PlainReporter
    from executor.verdict import dropped_tasks, exit_code, flight_verdict
    from vehicles.link import LinkError

    urls = dict(urls or {})
    console = Console(highlight=False)
    options = FlightOptions(speedup=args.speedup, min_battery=args.min_battery / 100.0,
                            connect_timeout=args.connect_timeout,
                            max_loss=getattr(args, "max_loss", 10.0) / 100.0,
                            preflight_only=preflight_only)
    if log_path is None:
        log_path = resolve_log_path(getattr(args, "log", None))
    use_tui = not args.no_tui and sys.stdout.isatty()
    reporter: Any = None if use_tui else PlainReporter(console)
    view: FlightView | None = None
    notify = (lambda ev: view(ev) if view is not None else None) if use_tui else reporter
    try:
        flight = Flight(plan, urls=urls, options=options, log_path=log_path, notify=notify)
    except FlightAborted as exc:
        raise BadInput(str(exc)) from None
    except OSError as exc:
        raise BadInput(f"--log: {log_path}: cannot write: {exc.strerror or exc}") from None
    for w in warnings or []:
        flight.event("plan_gate", w, level="warning")
    try:
        flight.open_links()
    except LinkError as exc:
        flight.close()
        vid = str(exc).split(":", 1)[0]
        where = url_source or (_url_source(plan, urls, vid) if vid in plan.mission.vehicle_ids
                               else "url")
        raise BadInput(f"{where}: {exc}") from None
    monitor = None
    if not preflight_only and not getattr(args, "no_monitor", False):
        from executor.monitor import MonitorArgumentError, attach_from_args

        try:
            monitor = attach_from_args(flight, plan, args)
        except MonitorArgumentError as exc:
            flight.close()
            raise BadInput(str(exc)) from None
    try:
        if use_tui:
            view = FlightView(flight, console=console)
            with view:
                result = flight.run()
        else:
            result = flight.run()
    finally:
        if monitor is not None:
            monitor.close()
    if result.bad_input:
        for p in result.problems:
            print(f"executor {NAME}: refused: {p}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for p in result.problems:
        console.print(f"[bold red]✗[/] {p}")
    for vid in result.lost:
        console.print(f"[bold red]✗[/] {vid}: {flight.lost[vid]}")
    extra = after(result, flight) if after is not None else None
    if extra:
        console.print(f"[bold red]✗[/] {extra}")
    if result.airborne:
        console.print(f"[bold red]✗[/] not confirmed disarmed on the ground: "
                      f"{', '.join(result.airborne)}")
    dropped = dropped_tasks(flight.events)
    if dropped:
        console.print(f"[bold red]✗[/] tasks dropped: {', '.join(dropped)}")
    status = "[green]OK[/]" if result.ok else (
        "[yellow]INTERRUPTED[/]" if result.interrupted else "[red]FAILED[/]")
    console.print(f"{status} ({result.stage}); log: {log_path}")
    verdict = None
    if not preflight_only:
        if result.mission_started:
            with console.status("analysing the flight log…"):
                verdict = flight_verdict(log_path)
            style = {True: "green", False: "red", None: "yellow"}[verdict.satisfied]
            line = verdict.line
            t_int = _interrupt_mission_time(flight)
            if t_int is not None:  # the part after it is the landing, not the plan
                line = line.replace("verdict:", f"verdict (interrupted at t = {t_int:.2f} s):",
                                    1)
            console.print(f"[{style}]{line}[/]")
        else:
            console.print("[yellow]verdict: none (the mission was not flown)[/]")
    code = exit_code(result, verdict, preflight_only=preflight_only, dropped=dropped)
    if extra and code == EXIT_OK:
        code = EXIT_FAILED
    return code


def _interrupt_mission_time(flight: Any) -> float | None:
    """Mission time of the first operator interrupt (None: not interrupted, or before t=0)."""
    s = flight.streamer
    first = next((e for e in flight.events if e.kind == "interrupt"), None)
    if first is None or s is None or s.mission_start is None:
        return None
    t = first.t - s.clock_of(s.mission_start)
    return t if t >= 0 else None


def run(args: argparse.Namespace) -> int:
    try:
        plan = load_plan(args.plan)
        urls = parse_connect(args.connect, plan)
        check_plan(plan, args.plan, urls)
        warnings = gate_plan(plan, args.plan, args.allow_infeasible)
        log_path = resolve_log_path(args.log)
        return fly(plan, args, urls, preflight_only=args.dry_run, log_path=log_path,
                   warnings=warnings)
    except GateRefused as exc:
        for line in exc.lines:
            print(f"executor fly: refused: {line}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BadInput as exc:
        print(f"executor fly: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
