"""``executor agent --vehicle ID --autopilot URL --mission FILE --session ID``: one vehicle's
onboard agent (:mod:`executor.agent`, docs/agents.md).

It connects to its autopilot over the local MAVLink link (``udpin://``, ``udpout://``,
``tcp://``, ``serial://``; ``--signing-key FILE`` where the autopilot signs), joins the bus
(``--bus ENDPOINT``: the rendezvous, default ``tcp/127.0.0.1:7447``; peer mode, multicast
scouting off; ``--bus-credentials DIR`` for the authenticated bus), takes plans and splices
only from the ground station of ``--session`` (and ``--station``, if given), and writes its own
flight log (``--log``). With ``--session-key FILE`` it flies only plans, splices and
heartbeats the ground station signed with that key, signs its own statuses and events with it
and takes only neighbours' statuses so signed (:mod:`executor.agent.auth`); ``--gcs URL``
forwards its vehicle's MAVLink stream to a GCS (``--gcs-control``: the GCS may command it).
Exit 0: its flight went to the end and the vehicle is disarmed on the ground; 1 otherwise
(no plan came, interrupted, not on the ground); 2: bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

NAME = "agent"
HELP = "fly one vehicle's trajectory from the ground station on its companion computer"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from executor.cli.commands.fly import _gcs_url as gcs_url
    from executor.cli.options import float_in

    positive_float = float_in(0.0, lo_open=True)

    p.add_argument("--vehicle", required=True, metavar="ID", help="this vehicle's mission id")
    p.add_argument("--autopilot", required=True, metavar="URL",
                   help="the local MAVLink link to the autopilot (udpin://, tcp://, serial://)")
    p.add_argument("--mission", required=True, metavar="FILE",
                   help="the mission (YAML) or a plan file holding it (plan.mcap); the "
                        "trajectory itself comes from the ground station")
    p.add_argument("--session", required=True, metavar="ID",
                   help="the ground station's session id (plans from any other are refused)")
    p.add_argument("--station", metavar="NAME",
                   help="accept plans only from this ground-station id")
    p.add_argument("--bus", metavar="ENDPOINT",
                   help="the bus rendezvous (default tcp/127.0.0.1:7447): listened on if "
                        "free, else joined")
    p.add_argument("--bus-credentials", metavar="DIR",
                   help="mutual-TLS certificates for the authenticated bus")
    p.add_argument("--bus-name", metavar="NAME", help="certificate name in --bus-credentials")
    p.add_argument("--log", metavar="FILE", help="flight log (default agent-ID-TIME.mcap)")
    p.add_argument("--speedup", type=positive_float, default=1.0, metavar="K",
                   help="vehicle seconds per wall second (simulators at --speedup K)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key of the link")
    p.add_argument("--horizon", type=positive_float, default=1.0, metavar="S",
                   help="separation prediction horizon, mission seconds (default 1)")
    p.add_argument("--no-separation", action="store_true",
                   help="do not hold on the neighbours' predicted distances")
    p.add_argument("--plan-timeout", type=positive_float, default=120.0, metavar="S",
                   help="wall seconds without a plan or a heartbeat of the ground station "
                        "before giving up (default 120)")
    p.add_argument("--gcs", action="append", default=[], metavar="URL", type=gcs_url,
                   help="forward the vehicle's MAVLink stream to a GCS (udpout://HOST:PORT or "
                        "udpin://HOST:PORT), repeatable; read-only unless --gcs-control")
    p.add_argument("--gcs-control", action="store_true",
                   help="let a --gcs station command the vehicle (a mode change or flight "
                        "command is a pilot takeover)")
    p.add_argument("--session-key", metavar="FILE",
                   help="fly only plans, splices and heartbeats signed with this key file "
                        "(executor keys new FILE; the ground station's --session-key); sign "
                        "this agent's statuses and events with it, take only signed "
                        "neighbours' statuses")


def load_mission(path: str) -> Any:
    """The mission of a YAML file or of a plan file; ``InputError`` (one line)."""
    from executor.errors import InputError
    from executor.files import input_file

    input_file(path, "--mission")
    try:
        if path.endswith(".mcap"):
            from planning.plan_io import read_plan

            return read_plan(path).mission
        from planning.mission import load_mission as load

        return load(path)
    except (OSError, ValueError, KeyError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(text if text.startswith(path) else f"{path}: {text}") from None


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from executor.agent.agent import Agent, AgentOptions
    from executor.agent.auth import SessionKey, SessionKeyError
    from executor.agent.guard import GuardOptions
    from executor.agent.protocol import agent_station
    from executor.bus.auth import bus_security_from_args
    from executor.bus.bus import Bus, BusError, validate_endpoint, validate_name
    from executor.errors import EXIT_BAD_INPUT, InputError
    from vehicles.signing import KeyFileError, SigningConfig

    console = Console(highlight=False, stderr=True)
    try:
        mission = load_mission(args.mission)
        if args.vehicle not in mission.vehicle_ids:
            raise InputError(f"--vehicle: {args.vehicle!r} is not in {args.mission} (it has "
                             f"{', '.join(mission.vehicle_ids)})")
        validate_name(args.session, "--session")
        if args.station:
            validate_name(args.station, "--station")
        if args.bus:
            validate_endpoint(args.bus)
        security = bus_security_from_args(args, default_name=agent_station(args.vehicle))
        signing = SigningConfig.from_file(args.signing_key) if args.signing_key else None
        session_key = SessionKey.from_file(args.session_key, args.session) \
            if args.session_key else None
        log_path = Path(args.log) if args.log else Path(time.strftime(
            f"agent-{args.vehicle}-%Y%m%d-%H%M%S.mcap"))
    except (InputError, KeyFileError, SessionKeyError) as exc:
        print(f"executor agent: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as exc:
        print(f"executor agent: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        bus = Bus.open(mission.name, rendezvous=args.bus, security=security,
                       station=agent_station(args.vehicle), session_id=args.session)
    except (BusError, ValueError) as exc:
        print(f"executor agent: error: --bus: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    options = AgentOptions(speedup=args.speedup, plan_timeout=args.plan_timeout,
                           guard=GuardOptions(separation=not args.no_separation,
                                              horizon=args.horizon),
                           gcs_urls=tuple(args.gcs), gcs_control=args.gcs_control)
    try:
        agent = Agent(mission, args.vehicle, args.autopilot, bus, ground_station=args.station,
                      log_path=log_path, options=options, signing=signing,
                      session_key=session_key)
        console.print(f"agent {args.vehicle}: autopilot {args.autopilot}, session "
                      f"{args.session}, waiting for its plan")
        result = agent.run()
    finally:
        bus.close()
    refused = {k: n for k, n in agent.verifier.summary().items()
               if n and k not in ("accepted", "unchecked")}
    if refused:
        console.print(f"[yellow]agent {args.vehicle}: refused (session key): "
                      + ", ".join(f"{n} {k}" for k, n in refused.items()) + "[/]")
    if result is None:
        console.print(f"[red]agent {args.vehicle}: no plan from the ground station[/]")
        return 1
    on_ground = agent._on_ground()
    for problem in result.problems:
        console.print(f"[red]agent {args.vehicle}: {problem}[/]")
    console.print(f"agent {args.vehicle}: {result.stage}, "
                  + ("disarmed on the ground" if on_ground else "NOT confirmed on the ground")
                  + f"; log {log_path}")
    return 0 if result.ok and on_ground else 1
