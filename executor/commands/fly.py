"""``executor fly plan.mcap``: fly a plan with real (or simulated) PX4/ArduPilot vehicles.

Connects to every vehicle of the plan (URLs from the mission, ``--connect ID=URL`` overrides),
checks them (heartbeat, position estimate, inside the home box, battery, link), takes them to
the plan's first samples, flies every trajectory on one mission clock, holds at home, lands and
disarms. ``--dry-run`` stops after the checks. Ctrl-C: hold then land; twice: land now.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

NAME = "fly"
HELP = "fly a plan (plan.mcap) with the mission's vehicles"

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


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
    p.add_argument("--log", metavar="PATH", help="flight log (default flight-<time>.mcap)")
    p.add_argument("--no-tui", action="store_true", help="no live view, events as lines")
    p.add_argument("--speedup", type=float, default=1.0, metavar="K",
                   help="simulation only: run the executor's clock K times faster (the "
                        "vehicles' simulated time must run at the same K)")
    p.add_argument("--min-battery", type=float, default=30.0, metavar="PERCENT",
                   help="refuse to start below this remaining charge (default 30)")
    p.add_argument("--connect-timeout", type=float, default=15.0, metavar="S")
    p.add_argument("--max-loss", type=float, default=10.0, metavar="PERCENT",
                   help="refuse to start on a link losing more packets (default 10)")
    p.add_argument("--no-monitor", action="store_true",
                   help="fly the plan as planned: no status bus, no monitor, no replanning")
    from executor.monitor import add_monitor_arguments

    add_monitor_arguments(p)


def load_plan(path: str) -> Any:
    """Read and validate a plan file; raises :class:`BadInput` (one line) on bad input."""
    if not Path(path).is_file():
        raise BadInput(f"{path}: cannot read: no such file")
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
        except LinkError as exc:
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
            except LinkError as exc:
                raise BadInput(f"{source}: mission.vehicles[{i}].url: {exc}") from None


def fly(plan: Any, args: argparse.Namespace, urls: dict[str, str] | None = None,
        preflight_only: bool = False) -> int:
    """Fly ``plan`` with the options of ``args``; returns the exit code."""
    from rich.console import Console

    from executor.flight import Flight, FlightAborted, FlightOptions
    from executor.flightlog import default_log_path
    from executor.tui import FlightView, PlainReporter

    console = Console(highlight=False)
    if not args.speedup > 0:
        raise BadInput(f"--speedup: must be positive, not {args.speedup}")
    options = FlightOptions(speedup=args.speedup, min_battery=args.min_battery / 100.0,
                            connect_timeout=args.connect_timeout,
                            max_loss=getattr(args, "max_loss", 10.0) / 100.0,
                            preflight_only=preflight_only)
    log_path = Path(args.log) if args.log else default_log_path()
    try:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log_path.touch()
    except OSError as exc:
        raise BadInput(f"--log: {log_path}: cannot write: {exc.strerror or exc}") from None
    use_tui = not args.no_tui and sys.stdout.isatty()
    reporter: Any = None if use_tui else PlainReporter(console)
    view: FlightView | None = None
    notify = (lambda ev: view(ev)) if use_tui else reporter
    try:
        flight = Flight(plan, urls=urls, options=options, log_path=log_path, notify=notify)
    except FlightAborted as exc:
        raise BadInput(str(exc)) from None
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
    for p in result.problems:
        console.print(f"[bold red]✗[/] {p}")
    for vid in result.lost:
        console.print(f"[bold red]✗[/] {vid}: {flight.lost[vid]}")
    verdict = "[green]OK[/]" if result.ok else "[red]FAILED[/]"
    console.print(f"{verdict} ({result.stage}); log: {log_path}")
    if result.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if result.ok else EXIT_FAILED


def run(args: argparse.Namespace) -> int:
    try:
        plan = load_plan(args.plan)
        urls = parse_connect(args.connect, plan)
        check_plan(plan, args.plan, urls)
        return fly(plan, args, urls, preflight_only=args.dry_run)
    except BadInput as exc:
        print(f"executor fly: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
