"""``executor fly plan.mcap --agents`` / ``executor dry-run plan.mcap --agents``: the
ground station of :mod:`executor.agent.ground` with the monitor attached (replanning and
attrition as without agents, splices sent to the agents), a status line per vehicle every
``show_every`` wall seconds, the verdict of its flight log and the flight's exit code.

In agent mode ``--bus ENDPOINT`` is the rendezvous of the ground station and its agents
(peer mode: listened on if free, else joined; default ``tcp/127.0.0.1:7447``), and
``--session ID`` the session id the agents were started with (default a fresh one, printed).
"""

from __future__ import annotations

import argparse
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from executor.agent.ground import GroundOptions, GroundStation
from executor.bus.bus import Bus


def open_agent_bus(mission_name: str, endpoint: str | None, session: str,
                   security: Any = None) -> Bus:
    """The ground station's side of the agents' bus (peer, the rendezvous ``endpoint``)."""
    return Bus.open(mission_name, rendezvous=endpoint, security=security, session_id=session)


def status_line(gs: GroundStation) -> str:
    """``uav1 OFFBOARD armed (1.0, 2.0, 3.0) v2 | uav2 …`` from the agents' last statuses."""
    parts = []
    t = gs.mission_time()
    for vid in gs.vids:
        st = gs.statuses.get(vid)
        if st is None:
            parts.append(f"{vid} —")
            continue
        p = ", ".join("?" if not math.isfinite(c) else f"{c:.1f}" for c in st.position)
        parts.append(f"{vid} {st.mode} {'armed' if st.armed else 'disarmed'} ({p}) "
                     f"v{st.plan_version}")
    when = f"t={t:5.1f}s " if math.isfinite(t) else ""
    return when + " | ".join(parts)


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

    from executor.analysis.verdict import exit_code, flight_verdict
    from executor.analysis.verdict import status_line as result_line
    from executor.bus.names import BusError
    from executor.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK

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
    for p in result.problems:
        console.print(f"[bold red]✗[/] {p}")
    extra = after(result, gs) if after is not None else None
    if extra:
        console.print(f"[bold red]✗[/] {extra}")
    if result.airborne:
        console.print("[bold red]✗[/] no agent reported its vehicle on the ground: "
                      + ", ".join(result.airborne))
    verdict = flight_verdict(log_path) if result.mission_started else None
    code = exit_code(result, verdict)
    if extra and code == EXIT_OK:
        code = EXIT_FAILED
    console.print(result_line(result, code, log_path))
    if verdict is not None:
        style = {True: "green", False: "red", None: "yellow"}[verdict.satisfied]
        console.print(f"[{style}]{verdict.line}[/]")
    else:
        console.print("[yellow]verdict: none (the mission was not flown)[/]")
    return code


def free_endpoint() -> str:
    """A loopback TCP endpoint free now (the kernel picks the port)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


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


def agent_log_path(log_path: Path, vehicle: str) -> Path:
    """``flight.mcap`` → ``flight-agent-<vehicle>.mcap``."""
    return log_path.with_name(f"{log_path.stem}-agent-{vehicle}{log_path.suffix}")


def slipped_agents(specs: list[Any]) -> list[str]:
    """The agents whose own log says their simulator slipped behind its speed-up (the mock's
    SIM_SLIP STATUSTEXT, in the agent's MAVLink log): ``"uav2: …"`` each."""
    from executor.analysis.analysis import AnalysisError, analyze_file

    out = []
    for spec in specs:
        try:
            a = analyze_file(spec.log)
        except (AnalysisError, OSError, ValueError):
            continue
        out += [f"{vid}: {text}" for vid, text in sorted(a.slipped.items())]
    return out
