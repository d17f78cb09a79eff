"""``executor fly plan.mcap --agents`` / ``executor dry-run plan.mcap --agents``: the
ground station of :mod:`executor.agent.ground` with the monitor attached (replanning and
attrition as without agents, splices sent to the agents), a status line per vehicle every
``show_every`` wall seconds, then the flight's report (:mod:`executor.cli.flight_report`, as
``fly`` reports: each lost vehicle with why, the tasks dropped in flight, a flight log that could
not be written completely, the verdict of its flight log and the exit code). The bus, endpoint
and log-path helpers are :mod:`executor.agent.station`'s.
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from executor.agent.ground import GroundOptions, GroundStation
from executor.agent.station import (
    agent_log_path,
    free_endpoint,
    open_agent_bus,
    slipped_agents,
    status_line,
)
from executor.cli.flight_report import report_flight
from executor.errors import EXIT_BAD_INPUT

__all__ = ["dry_run_agents", "fly_agents"]


def fly_agents(plan: Any, args: argparse.Namespace, *, log_path: Path, session: str,
               endpoint: str | None, security: Any = None,
               after: Callable[[Any, Any], str | None] | None = None,
               options: GroundOptions | None = None, show_every: float = 2.0,
               session_key_file: str | Path | None = None) -> int:
    """Fly ``plan`` through its agents; prints events, statuses and the verdict; the exit
    code (README). One function, read in the order a flight runs, so that every path out
    closes what it opened."""
    import sys

    from rich.console import Console
    from rich.markup import escape

    from executor.bus.names import BusError

    console = Console(highlight=False)
    key_file = session_key_file or getattr(args, "session_key", None)
    try:
        from executor.agent.auth import SessionKey

        key = SessionKey.from_file(key_file, session) if key_file else None
    except ValueError as exc:
        print(f"executor fly: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        bus = open_agent_bus(plan.mission.name, endpoint, session, security)
    except (BusError, ValueError) as exc:
        what = "--session" if "session" in str(exc) else "--bus"
        print(f"executor fly: error: {what}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    o = options or GroundOptions(speedup=args.speedup)

    def notify(ev: Any) -> None:
        style = {"warning": "yellow", "error": "bold red"}.get(ev.level, "")
        text = escape(ev.text)
        console.print(f"[{style}]{text}[/]" if style else text)

    gs = GroundStation(plan, bus, log_path=log_path, options=o, notify=notify,
                       session_key=key)
    monitor = None
    stop_show = threading.Event()
    try:
        if not getattr(args, "no_monitor", False):
            from executor.monitor.monitor import attach
            from executor.monitor.options import options_from_args

            monitor = attach(gs, plan, bus, options_from_args(args))

        def show() -> None:
            while not stop_show.wait(show_every):
                console.print(f"[dim]{escape(status_line(gs))}[/]")

        threading.Thread(target=show, name="ground-show", daemon=True).start()
        console.print(f"agent mode: session {session}, bus {endpoint or 'default rendezvous'}")
        result = gs.run()
    finally:
        stop_show.set()
        if monitor is not None:
            monitor.close()
        gs.close()
        bus.close()
    from executor.analysis.verdict import dropped_tasks

    log_error = getattr(gs.log, "error", None) if gs.log is not None else None
    return report_flight(console, result, log_path,
                         lost={vid: gs.lost.get(vid, "lost") for vid in result.lost},
                         after=(lambda: after(result, gs)) if after is not None else None,
                         airborne="no agent reported its vehicle on the ground",
                         dropped=dropped_tasks(list(gs.events)), log_error=log_error)


def dry_run_agents(plan: Any, args: argparse.Namespace, specs: list[Any], fleet: Any, *,
                   log_path: Path, plan_path: str) -> int:
    """``executor dry-run --agents``: one agent per mock (its log beside the ground
    station's: ``<log>-agent-<id>.mcap``; plans signed with ``--session-key``, or a fresh
    session key in a temporary folder), then :func:`fly_agents`; after the flight the
    agents are waited for (they end once their vehicle is down) and every mock is asked for
    its own end state."""
    from rich.console import Console

    from executor.agent.launch import AgentProcesses, AgentSpec
    from executor.bus.names import new_session_id

    console = Console(highlight=False)
    session = getattr(args, "session", None) or new_session_id()
    endpoint = getattr(args, "bus", None) or free_endpoint()
    agent_specs = [AgentSpec(s.vehicle_id, s.url, agent_log_path(log_path, s.vehicle_id))
                   for s in specs]
    import tempfile

    from vehicles.signing import write_key

    keys = tempfile.TemporaryDirectory(prefix="stlfleet-session-")
    key_file = getattr(args, "session_key", None)
    if not key_file:
        key_file = Path(keys.name) / "session.key"
        write_key(key_file)
    agents = AgentProcesses(agent_specs, plan_path, session, endpoint, args.speedup,
                            output_dir=log_path.parent, session_key=key_file)

    def after(result: Any, gs: Any) -> str | None:
        codes = agents.wait(30.0)
        for vid, code in codes.items():
            console.print(f"agent {vid}: exit {code}; log {agent_log_path(log_path, vid)}")
        states = fleet.end_states()
        for s in states.values():
            console.print(f"[{'green' if s.safe else 'bold red'}]mock end state: "
                          f"{s.describe()}[/]")
        bad = [vid for vid, s in states.items() if not s.safe]
        problems = [f"mocks not disarmed on the ground: {', '.join(bad)}"] if bad else []
        slipped = slipped_agents(agent_specs)
        if slipped:
            problems.append(f"the simulation slipped ({'; '.join(slipped)}): the verdict is "
                            "not a measurement; fly again at a lower --speedup")
        return "; ".join(problems) or None

    agents.start()
    console.print("started agents: " + ", ".join(f"{s.vehicle} ({s.autopilot})"
                                                  for s in agent_specs))
    try:
        return fly_agents(plan, args, log_path=log_path, session=session, endpoint=endpoint,
                          after=after, session_key_file=key_file)
    finally:
        agents.stop()
        keys.cleanup()
