"""``executor fly plan.mcap``: fly a plan with real (or simulated) PX4/ArduPilot vehicles.

Before anything is opened: the plan file, ``--connect`` overrides, every option's range, the
signing keys and the ``--log`` path are checked, and the plan gate
(:mod:`executor.flight.plan_gate`)
refuses a plan that is not feasible, not finite, not increasing in time, outside the workspace
or faster than the mission's limits (one line per reason, exit 2). Then every vehicle's link is
opened (a port in use, an unresolvable host: one line, exit 2), every vehicle checked
(:meth:`executor.flight.flight.Flight.preflight`: link, signing, estimator, position in its home
box,
battery, its own limits against the plan, the geofence uploaded and read back, the GCS-loss
failsafe), taken to the plan's first samples, flown on one mission clock, settled at home,
landed and confirmed disarmed. ``--dry-run`` stops after the checks.

Live viewing: ``--foxglove [HOST:]PORT`` (Foxglove WebSocket, :mod:`executor.live`),
``--gcs URL`` (MAVLink forwarding to QGroundControl / MAVProxy, read-only unless
``--gcs-control``). Authenticated links: ``--signing-key FILE`` (every vehicle) or
``--signing-key ID=FILE`` (one), and the mission vehicle's ``signing_key``; the bus:
``--bus-credentials DIR`` (:mod:`executor.bus.auth`).

Ctrl-C: hold then land; twice: land now; three times: exit, naming what is still airborne.
The flight ends with the analysis verdict of the log just written; the exit code is the README's
(0 satisfied, 1 violated / lost / dropped, 2 bad input, 130 interrupted).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from executor.cli.options import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    InputError,
    float_in,
    output_file,
    per_vehicle,
    percent,
    positive_float,
    vehicle_link,
    vehicle_options,
)

NAME = "fly"
HELP = "fly a plan (plan.mcap) with the mission's vehicles"

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "BadInput",
           "add_flight_arguments", "add_monitor_arguments", "check_plan", "fly", "load_plan",
           "resolve_log_path", "signing_from_args"]

MAX_SPEEDUP = 100.0
speedup_type = float_in(0.0, MAX_SPEEDUP, lo_open=True)
LOST_TIMEOUT = 1.5  # s of vehicle time (executor.monitor.monitor.MonitorOptions.lost_timeout)


class BadInput(ValueError):
    """One line naming the file or option and the field."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("plan", help="plan file (plan.mcap, from `executor plan`)")
    add_flight_arguments(p)
    p.add_argument("--connect", action="append", default=[], metavar="ID=URL",
                   type=connect_type,
                   help="override a vehicle's URL: udpin://HOST:PORT (listen), udp:// (the "
                        "same), udpout://HOST:PORT (send first), tcp://HOST:PORT (connect), "
                        "tcpin://HOST:PORT (listen), serial:///dev/ttyX:BAUD")
    p.add_argument("--dry-run", action="store_true",
                   help="connect and run the preflight checks, stop before arming")


def connect_type(text: str) -> tuple[str, str]:
    """``--connect ID=URL``: :func:`executor.cli.options.vehicle_link`, naming the vehicle in the
    error (``--connect: uav1: 'udpin://[::1:1': not a URL``)."""
    try:
        return vehicle_link(text)
    except argparse.ArgumentTypeError as exc:
        vid, sep, _url = str(text).partition("=")
        if sep and vid.strip() and not str(exc).startswith("expected"):
            raise argparse.ArgumentTypeError(f"{vid.strip()}: {exc}") from None
        raise


def _foxglove_type(text: str) -> tuple[str, int]:
    from executor.live import foxglove_endpoint  # only when the option is given

    return foxglove_endpoint(text)


def _gcs_url(text: str) -> str:
    """``--gcs URL``: udpout://HOST:PORT or udpin://HOST:PORT (checked, not opened)."""
    from vehicles.link import LinkError, parse_url

    try:
        a = parse_url(text)
    except (LinkError, ValueError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if a.scheme not in ("udpout", "udpin"):
        raise argparse.ArgumentTypeError(f"{text!r}: GCS forwarding takes udpout://HOST:PORT "
                                         f"or udpin://HOST:PORT, not {a.scheme}://")
    return text


# measured on this project's shared 2-core machine: three mocks and the executor hold x2 under
# load (the demo); at x4 under load a mock slipped (sys 3, "cannot keep up with speedup 4")
SUSTAINED = ("a 2-core machine under load sustains about x2 with three vehicles; a mock that "
             "cannot keep up slips, and the verdict then says it is not a measurement")
SPEEDUP_HELP_FLY = ("simulation only: run the executor's clock K times faster; the vehicles' "
                    f"simulated time must run at the same K (0 < K <= {MAX_SPEEDUP:g}; "
                    f"{SUSTAINED})")
SPEEDUP_HELP_DRY_RUN = (f"run the mocks and the executor's clock K times faster than the wall "
                        f"clock (default 1; 0 < K <= {MAX_SPEEDUP:g}; {SUSTAINED})")


def add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared with ``executor dry-run`` (cheap to build: nothing heavy is imported)."""
    p.add_argument("--log", metavar="FILE",
                   help="flight log file (MCAP; default ./flight-<time>.mcap)")
    p.add_argument("--no-tui", action="store_true", help="no live view, events as lines")
    p.add_argument("--speedup", type=speedup_type, default=1.0, metavar="K",
                   help=SPEEDUP_HELP_FLY)
    p.add_argument("--wall-clock", action="store_true",
                   help="stream the plan by the wall clock alone (by default the mission "
                        "clock does not run ahead of the slowest vehicle's own clock: a "
                        "simulator slower than wall time flies the plan at the plan's pace)")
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
    safety = p.add_argument_group("safety on the vehicles")
    safety.add_argument("--no-fence", action="store_true",
                        help="do not upload the mission workspace as each vehicle's geofence "
                             "(a warning: nothing then stops a vehicle at the workspace if "
                             "the ground station fails)")
    safety.add_argument("--gcs-loss-action", choices=("land", "rtl", "none"), default="land",
                        help="where a vehicle has no ground-station-loss failsafe (PX4 "
                             "NAV_DLL_ACT 0, ArduPilot FS_GCS_ENABLE 0, their defaults), set "
                             "this one for the flight and restore it after landing; none: "
                             "leave the vehicles' own (default land)")
    p.add_argument("--drag-feedforward", action="append", default=[], type=per_vehicle,
                   metavar="[ID=]K",
                   help="starting drag coefficient k (1/s, the acceleration sent is a + k·v, "
                        "estimated on in flight) for every vehicle whose mission entry has "
                        "none, or ID=K for one (over its mission value); PX4 SIH's airframe: "
                        "1.0")
    sec = p.add_argument_group("authenticated MAVLink links")
    sec.add_argument("--signing-key", action="append", default=[], type=per_vehicle,
                     metavar="[ID=]FILE",
                     help="MAVLink 2 signing key (64 hex characters, `executor keys new`) for "
                          "every vehicle, or ID=FILE for one; a mission vehicle's own "
                          "signing_key comes before the fleet's")
    live = p.add_argument_group("live view")
    live.add_argument("--foxglove", metavar="[HOST:]PORT", type=_foxglove_type, default=None,
                      help="serve the flight live to Foxglove over WebSocket on HOST:PORT "
                           "(host default 127.0.0.1, port 0 picks a free one and prints it); "
                           "open ws://HOST:PORT in Foxglove with docs/foxglove-layout.json")
    live.add_argument("--gcs", action="append", default=[], metavar="URL", type=_gcs_url,
                      help="forward every vehicle's MAVLink stream to a ground control "
                           "station (QGroundControl, MAVProxy), e.g. udpout://127.0.0.1:14550; "
                           "repeatable; read-only unless --gcs-control")
    live.add_argument("--gcs-control", action="store_true",
                      help="pass the GCS's commands and mode changes to the vehicles; one "
                           "that takes a vehicle away from the executor is a pilot takeover "
                           "(the executor stops flying it)")
    add_monitor_arguments(p)
    agents = p.add_argument_group("onboard agents (docs/agents.md)")
    agents.add_argument("--agents", action="store_true",
                        help="the vehicles' onboard agents (executor agent) fly: send them "
                             "their trajectories and splices over the bus, stream nothing; "
                             "--bus is then the agents' rendezvous")
    agents.add_argument("--session", metavar="ID",
                        help="with --agents: the session id the agents were started with "
                             "(default a fresh one)")
    agents.add_argument("--session-key", metavar="FILE",
                        help="with --agents: sign plans, splices and heartbeats with this key "
                             "file (executor keys new FILE), the agents' --session-key")


def add_monitor_arguments(parser: argparse.ArgumentParser) -> None:
    """``--bus ENDPOINT``, ``--no-replan``, ``--lost-timeout S`` and the bus credentials
    (:func:`executor.bus.auth.add_bus_security_arguments`); light to import (the monitor
    itself is imported only to fly)."""
    from executor.bus.auth import add_bus_security_arguments

    g = parser.add_argument_group("status bus and replanning")
    g.add_argument("--bus", metavar="ENDPOINT",
                   help="publish on the zenoh router at ENDPOINT (e.g. tcp/192.168.1.10:7447, "
                        "as a client); default: the loopback peer rendezvous")
    g.add_argument("--no-replan", action="store_true",
                   help="publish and monitor, but never replan (deviations, lost vehicles)")
    g.add_argument("--lost-timeout", type=positive_float, default=LOST_TIMEOUT,
                   metavar="S", help="a vehicle silent this long (vehicle seconds) is lost "
                                     f"(default {LOST_TIMEOUT:g}; at least 2.5 of the "
                                     "vehicle's own heartbeat intervals)")
    add_bus_security_arguments(g, default_name="station")


def load_plan(path: str) -> Any:
    """Read and validate a plan file; raises :class:`BadInput` (one line) on bad input."""
    from executor.cli.options import input_file

    try:
        input_file(path, "plan")
    except InputError as exc:
        raise BadInput(str(exc)) from None
    try:
        from planning import plan_io
    except ImportError as exc:
        raise BadInput(f"{path}: cannot read plans: planning.plan_io missing ({exc})") from None
    try:
        return plan_io.read_plan(path)
    except (OSError, ValueError, KeyError, RecursionError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BadInput(text if text.startswith(str(path)) else f"{path}: {text}") from None


def parse_connect(items: list[Any], plan: Any) -> dict[str, str]:
    """``--connect`` values (``(id, url)`` pairs from :func:`connect_type`, or ``ID=URL``
    strings) as {vehicle: url}, checked against the plan's vehicles."""
    pairs: list[tuple[str | None, Any]] = []
    for item in items:
        if isinstance(item, str):
            try:
                item = connect_type(item)
            except argparse.ArgumentTypeError as exc:
                raise BadInput(f"--connect: {exc}") from None
        pairs.append(item)
    try:
        urls = vehicle_options(pairs, plan.mission.vehicle_ids, "--connect")
    except InputError as exc:
        raise BadInput(str(exc)) from None
    if "*" in urls:  # (vehicle_link always names a vehicle)
        raise BadInput("--connect: expected ID=URL")
    return urls


def signing_from_args(items: list[Any], plan: Any, source: str) -> tuple[
        dict[str, Any], dict[str, str]]:
    """``--signing-key [ID=]FILE`` and the mission vehicles' ``signing_key``: each vehicle's
    :class:`vehicles.signing.SigningConfig` (None: unsigned) and key file. Precedence:
    ``ID=FILE``, the mission vehicle's key, the fleet's ``FILE``. Raises :class:`BadInput`
    naming the option or the mission field and the file."""
    from vehicles.signing import KeyFileError, SigningConfig

    keys = _per_vehicle_values(items, plan, "--signing-key")
    read: dict[str, Any] = {}
    configs: dict[str, Any] = {}
    paths: dict[str, str] = {}
    for i, v in enumerate(plan.mission.vehicles):
        own = getattr(v, "signing_key", None)
        if v.id in keys:
            path, where = keys[v.id], f"--signing-key {v.id}"
        elif own:
            path, where = own, f"{source}: mission.vehicles[{i}].signing_key"
        elif "*" in keys:
            path, where = keys["*"], "--signing-key"
        else:
            configs[v.id] = None
            continue
        if path not in read:
            try:
                read[path] = SigningConfig.from_file(path)
            except (KeyFileError, ValueError) as exc:
                raise BadInput(f"{where}: {exc}") from None
        configs[v.id] = read[path]
        paths[v.id] = str(path)
    return configs, paths


def _per_vehicle_values(items: list[Any], plan: Any, option: str) -> dict[str, Any]:
    """``[ID=]VALUE`` option items as {vehicle id or "*": value}; :class:`BadInput` naming
    ``option`` for an unknown vehicle or a repeated one."""
    pairs = [per_vehicle(i) if isinstance(i, str) else i for i in items]
    try:
        return vehicle_options(pairs, plan.mission.vehicle_ids, option)
    except InputError as exc:
        raise BadInput(str(exc)) from None


def drag_from_args(items: list[Any], plan: Any) -> Any:
    """``--drag-feedforward [ID=]K``: the plan with each vehicle's starting drag coefficient
    (``ID=K`` over the mission's value, ``K`` where the mission has none); raises
    :class:`BadInput` for an unknown vehicle or a value outside 0..the mission's maximum."""
    if not items:
        return plan
    from dataclasses import replace

    from planning.mission import MAX_DRAG_FEEDFORWARD

    values = _per_vehicle_values(items, plan, "--drag-feedforward")
    ks: dict[str, float] = {}
    for key, text in values.items():
        try:
            k = float(text)
        except ValueError:
            raise BadInput(f"--drag-feedforward: {text!r} is not a number") from None
        if not (0.0 <= k <= MAX_DRAG_FEEDFORWARD):
            raise BadInput(f"--drag-feedforward: {text} must be in 0..{MAX_DRAG_FEEDFORWARD:g}")
        ks[key] = k
    vehicles = []
    for v in plan.mission.vehicles:
        k = ks.get(v.id)
        if k is None and getattr(v, "drag_feedforward", None) is None:
            k = ks.get("*")
        vehicles.append(v if k is None else v.model_copy(update={"drag_feedforward": k}))
    return replace(plan, mission=plan.mission.model_copy(update={"vehicles": tuple(vehicles)}))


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
    from executor.flight.plan_gate import check_plan as gate

    result = gate(plan, allow_infeasible=allow_infeasible)
    if result.problems:
        raise GateRefused([f"{source}: {p}" for p in result.lines()])
    return result.warnings


class GateRefused(ValueError):
    """The plan gate refused the plan: ``lines`` one per reason."""

    def __init__(self, lines: list[str]) -> None:
        self.lines = lines
        super().__init__("; ".join(lines))

    def one_line(self, limit: int = 8) -> str:
        """Every reason on one line (the bad-input contract): the file once, then the
        reasons separated by ``; `` (the first ``limit``, and how many more)."""
        if not self.lines:
            return ""
        head, sep, _rest = self.lines[0].partition(": ")
        prefix = head + sep if sep and all(x.startswith(head + sep) for x in self.lines) \
            else ""
        reasons = [x[len(prefix):] for x in self.lines]
        text = "; ".join(reasons[:limit])
        if len(reasons) > limit:
            text += f"; and {len(reasons) - limit} more"
        return prefix + text


def resolve_log_path(option: str | None, plan: Any = None) -> Path:
    """``--log``: the flight log file to write (checked, not created; a directory is refused:
    give a file name); without it ``./flight-<time>.mcap``. With ``plan``, its file system must
    hold twice the log this mission writes (:func:`executor.log.flightlog.estimate_log_bytes`).
    Raises :class:`BadInput` before anything is connected."""
    from executor.log.flightlog import default_log_path

    path = default_log_path() if option is None else Path(option)
    try:
        path = output_file(path, "--log")
        if plan is not None:
            from executor.cli.options import check_free_space
            from executor.log.flightlog import estimate_log_bytes

            check_free_space(path, estimate_log_bytes(plan.mission).total, "--log")
    except InputError as exc:
        raise BadInput(str(exc)) from None
    return path


def _url_source(plan: Any, urls: dict[str, str], vid: str) -> str:
    if vid in urls:
        return f"--connect {vid}"
    index = plan.mission.vehicle_ids.index(vid)
    return f"mission.vehicles[{index}].url"


def flight_options(args: argparse.Namespace, preflight_only: bool = False) -> Any:
    """:class:`executor.flight.flight.FlightOptions` from the shared flight flags."""
    from executor.flight.flight import FlightOptions

    action = getattr(args, "gcs_loss_action", "land")
    return FlightOptions(speedup=args.speedup, lockstep=getattr(args, "lockstep_file", None),
                         min_battery=args.min_battery / 100.0,
                         connect_timeout=args.connect_timeout,
                         max_loss=getattr(args, "max_loss", 10.0) / 100.0,
                         preflight_only=preflight_only,
                         fence=not getattr(args, "no_fence", False),
                         follow_vehicle_clock=not getattr(args, "wall_clock", False),
                         gcs_loss_action=None if action == "none" else action)


def fly(plan: Any, args: argparse.Namespace, urls: dict[str, str] | None = None,
        preflight_only: bool = False, *, log_path: Path | None = None,
        warnings: list[str] | None = None, url_source: str | None = None,
        after: Any = None, signing: dict[str, Any] | None = None) -> int:
    """Fly ``plan`` with the options of ``args``; prints the verdict; returns the exit code.

    ``after(result, flight)`` runs after the flight, before the verdict (the dry run asks its
    mocks for their end state there) and may return an extra problem line. ``signing``: each
    vehicle's :class:`vehicles.signing.SigningConfig` (:func:`signing_from_args`).
    One function, the flight's script in order (open, attach, fly, report, verdict), so that
    every resource it opens is visibly closed on every path out.

    One function, read top to bottom as a flight runs from the command line (options,
    flight, hooks, run, verdict), so that every path out visibly closes what it opened."""
    from rich.console import Console

    from executor.analysis.verdict import dropped_tasks
    from executor.cli.flight_report import report_flight
    from executor.flight.flight import Flight, FlightAborted
    from executor.live.tui import FlightView, PlainReporter
    from vehicles.link import LinkError

    urls = dict(urls or {})
    console = Console(highlight=False)
    options = flight_options(args, preflight_only)
    if log_path is None:
        log_path = resolve_log_path(getattr(args, "log", None), plan)
    if signing is None:
        signing, _paths = signing_from_args(getattr(args, "signing_key", []), plan,
                                            getattr(args, "plan", "plan"))
    use_tui = not args.no_tui and sys.stdout.isatty()
    reporter: Any = None if use_tui else PlainReporter(console)
    view: FlightView | None = None
    notify = (lambda ev: view(ev) if view is not None else None) if use_tui else reporter
    try:
        flight = Flight(plan, urls=urls, options=options, log_path=log_path, notify=notify,
                        signing=signing, gcs_urls=list(getattr(args, "gcs", []) or []),
                        gcs_control=bool(getattr(args, "gcs_control", False)))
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
        text = str(exc)
        vid = text.split(":", 1)[0]
        if text.startswith("--gcs"):
            raise BadInput(text) from None
        where = url_source or (_url_source(plan, urls, vid) if vid in plan.mission.vehicle_ids
                               else "url")
        if where.startswith("--connect ") and text.startswith(f"{vid}: "):
            text = text[len(vid) + 2:]  # "--connect uav3: …" names the vehicle once
        raise BadInput(f"{where}: {text}") from None
    monitor = None
    live = None
    try:
        if not preflight_only and not getattr(args, "no_monitor", False):
            from executor.monitor.monitor import MonitorArgumentError, attach_from_args

            try:
                monitor = attach_from_args(flight, plan, args)
            except (MonitorArgumentError, InputError) as exc:
                raise BadInput(str(exc)) from None
        if not preflight_only:
            from executor.live import attach_from_args as attach_live

            try:
                live = attach_live(flight, plan, args, say=console.print)
            except InputError as exc:
                raise BadInput(str(exc)) from None
    except BadInput:
        if monitor is not None:
            monitor.close()
        flight.close()
        raise
    try:
        if use_tui:
            view = FlightView(flight, console=console)
            with view:
                result = flight.run()
        else:
            try:
                result = flight.run()
            finally:
                reporter.close()
    finally:
        if live is not None:
            live.close()
        if monitor is not None:
            monitor.close()
    log_error = getattr(flight.log, "error", None) if flight.log is not None else None
    return report_flight(console, result, log_path, command=NAME,
                         lost={vid: flight.lost[vid] for vid in result.lost},
                         after=(lambda: after(result, flight)) if after is not None else None,
                         dropped=dropped_tasks(flight.events), log_error=log_error,
                         preflight_only=preflight_only)


def check_monitor_options(args: argparse.Namespace) -> None:
    """The monitor's options and the bus credentials, checked before anything is opened."""
    if getattr(args, "no_monitor", False):
        return
    from executor.bus.auth import bus_security_from_args

    try:
        bus_security_from_args(args)
    except InputError as exc:
        raise BadInput(str(exc)) from None
    endpoint = getattr(args, "bus", None)
    if endpoint:
        from executor.bus.bus import validate_endpoint

        try:
            validate_endpoint(endpoint)
        except ValueError as exc:
            raise BadInput(f"--bus: {exc}") from None


def run(args: argparse.Namespace) -> int:
    try:
        plan = drag_from_args(args.drag_feedforward, load_plan(args.plan))
        urls = parse_connect(args.connect, plan)
        check_plan(plan, args.plan, urls)
        warnings = gate_plan(plan, args.plan, args.allow_infeasible)
        signing, _paths = signing_from_args(args.signing_key, plan, args.plan)
        check_monitor_options(args)
        log_path = resolve_log_path(args.log, plan)
        if getattr(args, "agents", False):
            from executor.bus.auth import bus_security_from_args
            from executor.bus.names import new_session_id
            from executor.cli.agent_mode import fly_agents

            return fly_agents(plan, args, log_path=log_path,
                              session=args.session or new_session_id(), endpoint=args.bus,
                              security=bus_security_from_args(args))
        return fly(plan, args, urls, preflight_only=args.dry_run, log_path=log_path,
                   warnings=warnings, signing=signing)
    except GateRefused as exc:
        print(f"executor fly: refused: {exc.one_line()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BadInput as exc:
        print(f"executor fly: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
