"""``executor dry-run plan.mcap``: fly a plan against one ``sitl_mock`` per vehicle.

Each vehicle i of the plan gets a mock of its flavour (``autopilot``) whose home is its mission
start projected to the ground, as a geodetic point: home = enu_to_geodetic(origin, (x, y, 0)).
The mock sends to a ground-station port P on 127.0.0.1 and binds P + 40 (PX4's multi-instance
layout). P is, in order: ``--base-port B`` + i; the port of the vehicle's ``udpin://`` URL;
14540 + i for any other URL (``tcp://`` as ArduPilot SITL uses, ``udpout://``, serial): the
mission's URLs are mapped onto the mocks' UDP ports, so one mission file serves both. When those
ports are taken (another program, another dry run) and no ``--base-port`` was given, free ports
are picked and named.

Before any mock starts, the plan gate, the options, ``--log`` and every ``--faults`` file
(:meth:`sitl_mock.faults.FaultSchedule.load`) are checked: a bad input is one line, exit 2.
At ``--speedup K`` the mocks' simulated time and the executor's clock both run K times faster
than the wall clock: the same flight, K times faster, same verdict. The mocks do not receive
the terminal's Ctrl-C (SIGINT is blocked in them): it is the executor's, which lands them. After
the flight every mock is asked for its end state (:mod:`executor.flight.endstate`) before it is
stopped: one still armed or in the air fails the dry run.
"""

from __future__ import annotations

import argparse
import signal
import socket
import sys
from dataclasses import dataclass, field
from typing import Any

from executor.cli.commands.fly import (
    EXIT_BAD_INPUT,
    BadInput,
    GateRefused,
    add_flight_arguments,
    check_monitor_options,
    check_plan,
    drag_from_args,
    fly,
    gate_plan,
    load_plan,
    resolve_log_path,
    signing_from_args,
)
from executor.cli.options import port as port_type

NAME = "dry-run"
HELP = "fly a plan against simulated vehicles (one sitl_mock per vehicle)"
LOCAL_PORT_OFFSET = 40
DEFAULT_BASE_PORT = 14540
LOOPBACK = "127.0.0.1"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from executor.cli.commands.fly import SPEEDUP_HELP_DRY_RUN

    p.add_argument("plan", help="plan file (plan.mcap)")
    add_flight_arguments(p)
    for action in p._actions:  # dry-run starts the mocks itself, at its own K
        if action.dest == "speedup":
            action.help = SPEEDUP_HELP_DRY_RUN
    add_mock_arguments(p)
    p.add_argument("--no-lockstep", action="store_true",
                   help="let the mocks' clocks run free of the ground station's (by default "
                        "they hold for each other, so a busy machine slows the simulation "
                        "instead of failing it)")


def add_mock_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared with ``executor demo``."""
    p.add_argument("--faults", action="append", default=[], metavar="[ID=]FILE",
                   help="sitl_mock faults YAML for every vehicle, or ID=FILE for one")
    p.add_argument("--mock-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for every mock (e.g. --mock-arg=--wind=0,1,0)")
    p.add_argument("--base-port", type=port_type, metavar="PORT",
                   help="mock i talks to 127.0.0.1:PORT+i and binds PORT+40+i (default: the "
                        "mission's udpin ports, else 14540+i; free ports if those are taken)")


@dataclass
class MockSpec:
    """One mock vehicle to start."""

    vehicle_id: str
    instance: int
    sysid: int
    autopilot: str
    home: tuple[float, float, float]
    gcs_port: int
    local_port: int
    speedup: float = 1.0
    faults: str | None = None
    setpoint_log: str | None = None
    extra: list[str] = field(default_factory=list)
    signing_key: str | None = None  # K1 key file: the mock signs and accepts only signed

    @property
    def url(self) -> str:
        """The ground station's URL for this mock."""
        return f"udpin://{LOOPBACK}:{self.gcs_port}"


def mission_ports(plan: Any, urls: dict[str, str] | None = None,
                  base_port: int | None = None) -> dict[str, int]:
    """Ground-station port of each vehicle's mock (see the module docstring)."""
    from vehicles.link import LinkError, parse_url

    urls = urls or {}
    out: dict[str, int] = {}
    for i, v in enumerate(plan.mission.vehicles):
        if base_port is not None:
            out[v.id] = base_port + i
            continue
        try:
            a = parse_url(urls.get(v.id, v.url))
        except (LinkError, ValueError):
            a = None
        if a is not None and a.scheme == "udpin" and a.port:
            out[v.id] = a.port
        else:
            out[v.id] = DEFAULT_BASE_PORT + i
    return out


def mock_specs(plan: Any, speedup: float = 1.0, urls: dict[str, str] | None = None,
               faults: dict[str, str] | None = None, ground_z: float = 0.0, *,
               ports: dict[str, int] | None = None) -> list[MockSpec]:
    """One :class:`MockSpec` per vehicle of ``plan`` (see the module docstring); ``ports``
    (vehicle → ground-station port) overrides :func:`mission_ports`."""
    from vehicles.frames import enu_to_geodetic

    faults = faults or {}
    m = plan.mission
    ports = ports or mission_ports(plan, urls)
    specs = []
    for i, v in enumerate(m.vehicles):
        p = ports[v.id]
        if not 1 <= p <= 65535 - LOCAL_PORT_OFFSET:
            raise BadInput(f"mission.vehicles[{i}].url: port {p} leaves no room for the mock's "
                           f"own port {p}+{LOCAL_PORT_OFFSET}")
        home = enu_to_geodetic(m.world.origin, (v.start[0], v.start[1], ground_z))
        specs.append(MockSpec(v.id, i, v.sysid or i + 1, v.autopilot,
                              (home.lat, home.lon, home.alt), p, p + LOCAL_PORT_OFFSET,
                              speedup, faults.get(v.id, faults.get("*"))))
    return specs


def port_free(port: int) -> bool:
    """Whether a UDP socket can bind 127.0.0.1:``port`` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return False
    return True


def free_ports(n: int) -> list[int]:
    """``n`` distinct UDP ports free on loopback (the OS's choice), each with +40 free too."""
    out: list[int] = []
    held: list[socket.socket] = []
    try:
        while len(out) < n:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((LOOPBACK, 0))
            held.append(s)
            p = s.getsockname()[1]
            if p + LOCAL_PORT_OFFSET <= 65535 and p not in out \
                    and p + LOCAL_PORT_OFFSET not in out and port_free(p + LOCAL_PORT_OFFSET):
                out.append(p)
    finally:
        for s in held:
            s.close()
    return out


def choose_ports(plan: Any, base_port: int | None) -> tuple[dict[str, int], str | None]:
    """The mocks' ground-station ports, and a note when taken ones were replaced; raises
    :class:`BadInput` when ``--base-port``'s ports are taken or overlap."""
    if base_port is not None:
        from executor.cli.options import InputError, check_port_block

        try:
            check_port_block(base_port, len(plan.mission.vehicles) + LOCAL_PORT_OFFSET)
        except InputError as exc:
            raise BadInput(str(exc)) from None
    ports = mission_ports(plan, base_port=base_port)
    used = [q for p in ports.values() for q in (p, p + LOCAL_PORT_OFFSET)]
    dup = sorted({q for q in used if used.count(q) > 1})
    taken = sorted(q for q in set(used) if not port_free(q))
    if base_port is not None:
        if dup:
            raise BadInput(f"--base-port {base_port}: port {dup[0]} would be used twice")
        if taken:
            raise BadInput(f"--base-port {base_port}: port {taken[0]} is in use on {LOOPBACK}")
        return ports, None
    if not dup and not taken:
        return ports, None
    fresh = free_ports(len(ports))
    new = dict(zip(ports, fresh, strict=True))
    why = (f"ports {', '.join(map(str, taken))} are in use" if taken
           else f"port {dup[0]} is used by two vehicles")
    note = (f"{why}: the mocks use " + ", ".join(f"{vid} {p}/{p + LOCAL_PORT_OFFSET}"
                                                for vid, p in new.items())
            + " instead (--base-port chooses)")
    return new, note


class MockFleetProcesses:
    """The plan's mocks, started, awaited (READY) and stopped by
    :class:`sitl_mock.launcher.MockFleet` — one process per :class:`MockSpec`.

    SIGINT is blocked while they are spawned, so they inherit it blocked: a Ctrl-C in the
    terminal reaches the executor (which lands them), not the simulated vehicles."""

    def __init__(self, specs: list[MockSpec], ready_timeout: float = 15.0,
                 stderr: Any = None, log_dir: str | None = None, lockstep: bool = True
                 ) -> None:
        """``lockstep``: the mocks hold for a ground station that joins
        :attr:`lockstep_path` (``FlightOptions.lockstep``), see :mod:`sitl_mock.lockstep`."""
        from sitl_mock.launcher import MockFleet, VehicleSpec

        speedups = {s.speedup for s in specs}
        if len(speedups) != 1:
            raise ValueError(f"one speedup for every mock, not {sorted(speedups)}")
        self.specs = specs
        vehicles = [
            VehicleSpec(instance=s.instance, sysid=s.sysid, home=s.home, autopilot=s.autopilot,
                        faults=s.faults, gcs_port=s.gcs_port, local_port=s.local_port,
                        extra_args=tuple(s.extra) + (("--setpoint-log", s.setpoint_log)
                                                     if s.setpoint_log else ()),
                        signing_key=s.signing_key, name=s.vehicle_id)
            for s in specs
        ]
        self.log_dir = log_dir
        self.fleet = MockFleet(vehicles, speedup=speedups.pop(), startup_timeout=ready_timeout,
                               log_dir=log_dir, lockstep=lockstep)

    @property
    def lockstep_path(self) -> str | None:
        """The running fleet's lockstep file (None: not started, or no lockstep)."""
        p = self.fleet.lockstep_path
        return None if p is None else str(p)

    def console_lines(self) -> dict[str, list[str]]:
        """What each mock wrote on its console (with ``log_dir``), each distinct message once,
        without the logging date and logger name: {vehicle: lines}."""
        import re
        from pathlib import Path

        if self.log_dir is None:
            return {}
        out: dict[str, list[str]] = {}
        for s in self.specs:
            path = Path(self.log_dir) / f"sitl_sys{s.sysid}.log"
            try:
                text = path.read_text(errors="replace")
            except OSError:
                continue
            seen: list[str] = []
            for line in text.splitlines():
                line = re.sub(r"^\d{4}-\d\d-\d\d [\d:,.]+ ", "", line.strip())
                line = re.sub(r"^(sitl_mock(\.\w+)*:? ?)(WARNING|INFO|ERROR|DEBUG)?:? ?", "",
                              line)
                if line and line not in seen:
                    seen.append(line)
            if seen:
                out[s.vehicle_id] = seen
        return out

    def validate(self) -> None:
        """Every mock's inputs (speed-up, faults, keys, parameters, ports), before any starts:
        :class:`sitl_mock.launcher.FleetConfigError`, one line."""
        self.fleet.validate()

    def start(self) -> MockFleetProcesses:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self.fleet.start()
        except (TimeoutError, RuntimeError) as exc:
            ports = ", ".join(f"{s.vehicle_id} {s.gcs_port}/{s.local_port}" for s in self.specs)
            raise RuntimeError(f"mock vehicles did not start ({exc}; ports {ports})") from None
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self.fleet.stop(timeout)

    def end_states(self, timeout: float = 5.0) -> dict[str, Any]:
        """Ask every mock how it is now (:func:`executor.flight.endstate.probe_all`)."""
        from executor.flight.endstate import probe_all

        keys = {s.vehicle_id: s.signing_key for s in self.specs}
        return probe_all([(s.vehicle_id, s.url, s.autopilot, s.sysid) for s in self.specs],
                         timeout=timeout, signing_keys=keys)

    def __enter__(self) -> MockFleetProcesses:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def check_faults(items: list[str], plan: Any) -> dict[str, str]:
    """``--faults [ID=]FILE``: each file read and validated now (one line, the file and field)."""
    from executor.cli.options import InputError, input_file
    from sitl_mock.faults import FaultError, FaultSchedule

    out: dict[str, str] = {}
    for item in items:
        vid, sep, path = item.partition("=")
        if not sep:
            vid, path = "*", item
        elif vid not in plan.mission.vehicle_ids:
            raise BadInput(f"--faults: unknown vehicle {vid!r} (the plan has "
                           f"{', '.join(plan.mission.vehicle_ids)})")
        try:
            input_file(path, "--faults", max_bytes=1_000_000)
            FaultSchedule.load(path)
        except (InputError, FaultError) as exc:
            raise BadInput(f"--faults: {exc}") from None
        out[vid] = path
    return out


def check_mock_args(items: list[str]) -> None:
    """``--mock-arg`` values parsed with the mock's own parser now (one line naming
    ``--mock-arg``), not reported once per mock after they started."""
    from executor.cli.options import one_line
    from sitl_mock.cli import build_parser

    parser = build_parser()

    def error(message: str) -> None:
        raise BadInput(f"--mock-arg: {one_line(message)}")

    parser.error = error  # type: ignore[method-assign]
    _ns, extra = parser.parse_known_args(list(items))
    if extra:
        raise BadInput(f"--mock-arg: {' '.join(extra)}: not a sitl_mock option")


def run(args: argparse.Namespace) -> int:
    """Start the plan's mocks and fly it. One function so that every input is visibly
    checked (one line, exit 2) before the first mock starts, and the mocks stop on every
    path out (the ``finally``)."""
    from rich.console import Console
    from rich.markup import escape

    from executor.analysis.analysis import SLIP_MARKERS
    from sitl_mock.launcher import FleetConfigError

    console = Console(highlight=False)
    try:
        plan = drag_from_args(args.drag_feedforward, load_plan(args.plan))
        # every URL is mapped onto a mock port: only the trajectories are checked here
        check_plan(plan, args.plan, dict.fromkeys(plan.mission.vehicle_ids, ""))
        warnings = gate_plan(plan, args.plan, args.allow_infeasible)
        signing, key_paths = signing_from_args(args.signing_key, plan, args.plan)
        check_monitor_options(args)
        log_path = resolve_log_path(args.log, plan)
        faults = check_faults(args.faults, plan)
        check_mock_args(args.mock_arg)
        ports, note = choose_ports(plan, args.base_port)
        specs = mock_specs(plan, args.speedup, faults=faults, ports=ports)
        for s in specs:
            s.extra = list(args.mock_arg)
            s.signing_key = key_paths.get(s.vehicle_id)
        import tempfile

        mock_logs = tempfile.TemporaryDirectory(prefix="stlfleet-mocks-")
        fleet = MockFleetProcesses(specs, log_dir=mock_logs.name,
                                   lockstep=not getattr(args, "no_lockstep", False))
        fleet.validate()
    except FleetConfigError as exc:
        print(f"executor dry-run: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except GateRefused as exc:
        print(f"executor dry-run: refused: {exc.one_line()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BadInput as exc:
        print(f"executor dry-run: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if note:
        console.print(f"[yellow]{note}[/]")
    console.print(f"starting {len(specs)} mock vehicle(s) at x{args.speedup:g}: " + ", ".join(
        f"{s.vehicle_id} ({s.autopilot}, {s.url}{', signed' if s.signing_key else ''})"
        for s in specs))
    try:
        fleet.start()
    except RuntimeError as exc:
        for vid, lines in fleet.console_lines().items():
            for line in lines[-3:]:
                print(f"  mock {vid}: {line}", file=sys.stderr)
        print(f"executor dry-run: error: {exc}", file=sys.stderr)
        # a mock that refused its own arguments is bad input, not a failed flight
        return EXIT_BAD_INPUT if "exited with code 2" in str(exc) else 1
    urls = {s.vehicle_id: s.url for s in specs}

    def after(result: Any, flight: Any) -> str | None:
        if result.interrupted >= 3:
            return None  # the operator wants out: the mocks are stopped as they are
        states = fleet.end_states()
        for s in states.values():
            style = "green" if s.safe else "bold red"
            console.print(f"[{style}]mock end state: {s.describe()}[/]")
        slipped = []
        for vid, lines in fleet.console_lines().items():
            for line in lines:
                console.print(f"[dim]mock {vid}: {escape(line)}[/]")
            # the mock's console line without a time (older mocks); one that reports SIM_SLIP
            # also sends it as a STATUSTEXT, which the verdict judges by its mission time
            if any("cannot keep up" in line and SLIP_MARKERS[0] not in line for line in lines):
                slipped.append(vid)
        bad = [vid for vid, s in states.items() if not s.safe]
        problems = [f"mocks not disarmed on the ground: {', '.join(bad)}"] if bad else []
        if slipped:
            problems.append(f"the simulation slipped ({', '.join(slipped)} could not keep up "
                            f"with speedup {args.speedup:g}): the verdict is not a "
                            "measurement; fly again at a lower --speedup")
        return "; ".join(problems) or None

    if getattr(args, "agents", False):
        from executor.cli.agent_mode import dry_run_agents

        try:
            return dry_run_agents(plan, args, specs, fleet, log_path=log_path,
                                  plan_path=args.plan)
        finally:
            fleet.stop()
            mock_logs.cleanup()
    # the executor joins the mocks' lockstep (the agents above fly on their own clocks)
    args.lockstep_file = fleet.lockstep_path
    try:
        return fly(plan, args, urls, log_path=log_path, warnings=warnings,
                   url_source="mock port", after=after, signing=signing)
    except BadInput as exc:
        print(f"executor dry-run: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        fleet.stop()
        mock_logs.cleanup()
