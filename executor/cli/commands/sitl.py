"""``executor sitl``: start mock vehicles on loopback and print their ground-station URLs.

Without ``--mission``: N vehicles; vehicle i (0-based) is system id i + 1, binds
127.0.0.1:(base+40+i) and talks to the ground station on 127.0.0.1:(base+i), as PX4's
multi-instance SITL does; homes are ``--spacing`` metres apart eastwards from ``--home``.

With ``--mission FILE`` (a mission YAML or a plan.mcap): one vehicle per mission vehicle, with
its flavour and system id, booting at its start point projected to the ground (geodetic from
``world.origin``, as ``executor dry-run`` places its mocks) and reachable at the vehicle's own
URL, so that ``executor fly`` connects unchanged: ``udpin://127.0.0.1:P`` (the mock sends to P,
binds P+40), ``udpout://127.0.0.1:P`` (the mock binds P and answers whoever talks), ``tcp://``
``127.0.0.1:P`` (the mock serves TCP on P, as ArduPilot SITL serves 5760). Other URLs
(``tcpin``, ``serial``, hosts other than loopback) are refused in one line naming the vehicle.
Signing: a vehicle's ``signing_key`` in the mission, else ``--signing-key`` for all. As
ArduPilot keeps its key in storage, a vehicle keeps a key it was given (or provisioned with
SETUP_SIGNING) in its state file under ``--state-dir`` (or, with ``--keep-state``, a per-user
temporary directory; by default every start has fresh storage): the listing says ``signed
<fingerprint>`` for every vehicle that signs, whichever way it got its key.

Ports: when the default ports (or a mission's) are taken by another program, the vehicles
get free ones instead and the listing says so, with the ``--connect ID=URL`` options that make
``executor fly`` reach them; ports named by ``--base-port`` that are taken are refused (exit 2).

Every input is checked before any vehicle starts (one line on stderr, exit 2). Runs until
Ctrl-C or SIGTERM, then stops them all.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

NAME = "sitl"
HELP = "start mock PX4/ArduPilot vehicles (sitl_mock) and print their URLs"
LOCAL_PORT_OFFSET = 40
MAX_SPACING_M = 10_000.0
_LOOPBACK = ("127.0.0.1", "localhost")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from executor.cli import options
    from sitl_mock.cli import DEFAULT_HOME, HOME_SPACING_M, add_fleet_arguments, parse_home

    parser.add_argument("--count", type=int, default=None,
                        help="number of vehicles (default 1, or the mission's)")
    parser.add_argument("--mission", metavar="FILE",
                        help="a mission YAML or a plan.mcap: one vehicle per mission vehicle "
                             "at its start point, flavour and URL")
    def home(text: str) -> tuple[float, float, float]:
        try:
            return parse_home(text)
        except argparse.ArgumentTypeError as exc:  # argparse names the option itself
            raise argparse.ArgumentTypeError(str(exc).removeprefix("--home: ")) from None

    home.__name__ = "home"
    parser.add_argument("--home", type=home, default=DEFAULT_HOME, metavar="LAT,LON,ALT",
                        help="home of vehicle 0 (default PX4's SITL home); write "
                             "--home=LAT,LON,ALT for a negative latitude")
    parser.add_argument("--spacing", type=options.float_in(0.0, MAX_SPACING_M),
                        default=HOME_SPACING_M, metavar="M",
                        help="distance between consecutive homes, eastwards (m, 0.."
                             f"{MAX_SPACING_M:g})")
    # the speed-up executor fly/dry-run accept (a mock alone, python -m sitl_mock, takes more)
    add_fleet_arguments(parser, max_speedup=options.MAX_SPEEDUP)
    parser.add_argument("--state-dir", metavar="DIR",
                        help="where the vehicles keep their signing keys across restarts "
                             "(default: fresh storage each start; --keep-state: a per-user "
                             "temporary directory)")
    parser.add_argument("--mock-arg", action="append", default=[], metavar="ARG",
                        help="extra argument for every mock (e.g. --mock-arg=--realism-off=all)")
    parser.add_argument("--setpoint-log-dir", metavar="DIR",
                        help="write setpoints_sys<N>.log per vehicle into DIR")
    parser.add_argument("--log-dir", metavar="DIR", help="per-vehicle stderr logs")
    helps = {
        "seed": "seed of the simulated noise, wind and packet loss (default 0: every run "
                "flies the same)",
        "autopilot": "flavour of the vehicles without --mission (default px4; with --mission "
                     "each vehicle's own)",
        "base_port": "PX4 multi-instance base: vehicle i binds base+40+i, sends to base+i "
                     "(default 14540, free ones if those are taken)",
    }
    for action in parser._actions:  # the shared fleet options (sitl_mock.cli) without help
        if action.dest in helps:
            action.help = helps[action.dest]
    parser.set_defaults(base_port=None)  # None: 14540, or free ports if those are taken


class SitlInputError(ValueError):
    """Bad input for ``executor sitl`` (one line)."""


def _quick_fault_args(args: argparse.Namespace) -> list[str]:
    extra: list[str] = []
    for flag in ("wind", "packet_loss", "latency", "estimator_fail"):
        value = getattr(args, flag, None)
        if value:
            extra += [f"--{flag.replace('_', '-')}", value]
    for flag in ("gust", "push", "link_cut"):
        for value in getattr(args, flag) or []:
            extra += [f"--{flag.replace('_', '-')}", value]
    if args.crash_at is not None:
        extra += ["--crash-at", repr(args.crash_at)]
    if args.offboard_loss_action:
        extra += ["--offboard-loss-action", args.offboard_loss_action]
    if args.realism_off:
        extra += ["--realism-off", ",".join(sorted(args.realism_off))]
    if args.drag is not None:
        extra += ["--drag", repr(args.drag)]
    if args.bad_estimate:
        extra.append("--bad-estimate")
    return extra


def load_mission_of(path: str) -> Any:
    """The mission of a mission YAML or a plan.mcap; raises SitlInputError (one line)."""
    from executor.cli.options import InputError, input_file

    try:
        p = input_file(path, "--mission")  # a FIFO would block, a directory is no mission
    except InputError as exc:
        raise SitlInputError(str(exc)) from None
    try:
        with p.open("rb") as f:
            head = f.read(8)
    except OSError as exc:
        raise SitlInputError(f"{path}: --mission: cannot read ({exc.strerror})") from None
    try:
        if head == b"\x89MCAP0\r\n":
            from planning.plan_io import read_plan

            return read_plan(p).mission
        from planning.mission import load_mission

        # only the vehicles matter here: a mission too big to plan still names its vehicles
        return load_mission(p, plannable=False)
    except (ValueError, OSError, KeyError, RecursionError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SitlInputError(text if text.startswith(str(path)) else f"{path}: {text}") \
            from None


def mission_vehicle_specs(mission: Any, default_key: str | None = None,
                          source: str = "mission") -> list:
    """One :class:`sitl_mock.launcher.VehicleSpec` per mission vehicle (start on the ground,
    geodetic from world.origin; ports from its URL); raises SitlInputError naming it."""
    from urllib.parse import urlsplit

    from sitl_mock.launcher import VehicleSpec
    from vehicles.frames import enu_to_geodetic

    specs = []
    for i, v in enumerate(mission.vehicles):
        where = f"{source}: vehicles[{i}] ({v.id})"
        parts = urlsplit(v.url)
        scheme = parts.scheme.lower()
        try:
            port = parts.port
        except ValueError:
            port = None
        host = parts.hostname or "127.0.0.1"
        if scheme not in ("udpin", "udp", "udpout", "tcp") or port is None:
            raise SitlInputError(f"{where}.url: {v.url!r}: a mock can serve udpin://, udp://, "
                                 "udpout:// or tcp://127.0.0.1:PORT")
        if host not in _LOOPBACK:
            raise SitlInputError(f"{where}.url: {v.url!r}: mocks run on loopback only "
                                 "(127.0.0.1)")
        home = enu_to_geodetic(mission.world.origin, (v.start[0], v.start[1], 0.0))
        kw: dict[str, Any] = {}
        if scheme in ("udpin", "udp"):
            kw.update(gcs_port=port, local_port=port + LOCAL_PORT_OFFSET)
            if port + LOCAL_PORT_OFFSET > 65535:
                raise SitlInputError(f"{where}.url: port {port} + {LOCAL_PORT_OFFSET} for the "
                                     "vehicle's own port is above 65535")
        elif scheme == "udpout":
            kw.update(gcs_port=0, local_port=port)
        else:
            kw.update(tcp_port=port)
        key = getattr(v, "signing_key", None) or default_key
        specs.append(VehicleSpec(instance=i, sysid=v.sysid or i + 1,
                                 home=(home.lat, home.lon, home.alt), autopilot=v.autopilot,
                                 signing_key=key, name=v.id, **kw))
    return specs


def _udp_free(port: int) -> bool:
    from executor.cli.commands.dry_run import port_free

    return port_free(port)


def _tcp_free(port: int) -> bool:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_tcp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def spec_ports(spec: Any, base_port: int) -> list[tuple[str, int]]:
    """The (protocol, port) pairs vehicle ``spec`` binds or sends to on loopback."""
    if spec.tcp_port is not None:
        return [("tcp", spec.tcp_port)]
    gcs = spec.gcs_port if spec.gcs_port is not None else base_port + spec.instance
    local = spec.local_port if spec.local_port is not None else \
        base_port + LOCAL_PORT_OFFSET + spec.instance
    return [("udp", p) for p in (gcs, local) if p]


def taken_ports(specs: list, base_port: int) -> list[int]:
    """The ports of ``specs`` another program holds now (or two vehicles would share)."""
    pairs = [pp for s in specs for pp in spec_ports(s, base_port)]
    ports = [p for _proto, p in pairs]
    out = {p for p in ports if ports.count(p) > 1}
    out |= {p for proto, p in pairs if not (_tcp_free(p) if proto == "tcp" else _udp_free(p))}
    return sorted(out)


def move_to_free_ports(specs: list, base_port: int) -> list:
    """``specs`` with every vehicle that uses a taken port moved to free ones (the OS's
    choice, +40 free too for UDP), the others unchanged."""
    from dataclasses import replace

    from executor.cli.commands.dry_run import free_ports

    taken = set(taken_ports(specs, base_port))
    moving = [s for s in specs if any(p in taken for _q, p in spec_ports(s, base_port))]
    fresh = iter(free_ports(len(moving)))
    out = []
    for s in specs:
        if s not in moving:
            out.append(s)
        elif s.tcp_port is not None:
            out.append(replace(s, tcp_port=_free_tcp_port()))
        elif s.gcs_port == 0:  # udpout: the vehicle binds one port and answers whoever talks
            out.append(replace(s, local_port=next(fresh)))
        else:
            p = next(fresh)
            out.append(replace(s, gcs_port=p, local_port=p + LOCAL_PORT_OFFSET))
    return out


def build_specs(args: argparse.Namespace) -> list:
    """The fleet to start; raises SitlInputError (one line) for bad input."""
    from sitl_mock.cli import default_home
    from sitl_mock.launcher import VehicleSpec

    if args.mission:
        mission = load_mission_of(args.mission)
        specs = mission_vehicle_specs(mission, args.signing_key, args.mission)
        if args.count is not None and args.count != len(specs):
            raise SitlInputError(f"--count: {args.count}, but {args.mission} has "
                                 f"{len(specs)} vehicle(s)")
        return specs
    count = 1 if args.count is None else args.count
    if not 1 <= count <= 200:
        raise SitlInputError(f"--count: must be in 1..200, not {count}")
    if args.base_port is None:
        return [VehicleSpec(i, i + 1, default_home(i, args.home, args.spacing),
                            autopilot=args.autopilot, faults=args.faults,
                            signing_key=args.signing_key)
                for i in range(count)]
    if not 1024 <= args.base_port <= 65535 - LOCAL_PORT_OFFSET - count:
        raise SitlInputError(f"--base-port: {args.base_port} out of range (1024.."
                             f"{65535 - LOCAL_PORT_OFFSET - count} for {count} vehicle(s))")
    return [VehicleSpec(i, i + 1, default_home(i, args.home, args.spacing),
                        autopilot=args.autopilot, faults=args.faults,
                        signing_key=args.signing_key)
            for i in range(count)]


def run(args: argparse.Namespace) -> int:
    import signal
    import time
    from dataclasses import replace

    from executor.cli.commands.dry_run import DEFAULT_BASE_PORT
    from sitl_mock.launcher import FleetConfigError, MockFleet
    from sitl_mock.params import ParamError, parse_assignments
    from sitl_mock.signing import default_state_file

    moved = False
    try:
        specs = build_specs(args)
        base_port = DEFAULT_BASE_PORT if args.base_port is None else args.base_port
        taken = taken_ports(specs, base_port)
        if taken and args.base_port is not None:
            raise SitlInputError(f"--base-port {args.base_port}: port {taken[0]} is in use on "
                                 "127.0.0.1 (leave --base-port out for free ports)")
        if taken:
            specs = move_to_free_ports(specs, base_port)
            moved = True
        params = parse_assignments(args.param)
        if args.mission and args.faults:
            specs = [replace(s, faults=args.faults) for s in specs]
        state_dir = args.state_dir or (
            str(default_state_file(1, 1).parent) if args.keep_state else None)
        fleet = MockFleet(specs, speedup=args.speedup, seed=args.seed,
                          ready_delay=args.ready_delay, base_port=base_port,
                          setpoint_log_dir=args.setpoint_log_dir, log_dir=args.log_dir,
                          extra_args=_quick_fault_args(args) + list(args.mock_arg),
                          state_dir=state_dir, params=params)
        fleet.validate()
    except (SitlInputError, FleetConfigError, ParamError) as exc:
        print(f"executor sitl: error: {exc}", file=sys.stderr)
        return 2
    # the signals received: a list, because appending is safe in a handler and setting an
    # Event is not (the handler may run inside that Event's own wait, holding its lock)
    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        fleet.start()
    except (RuntimeError, TimeoutError) as exc:
        print(f"executor sitl: error: {exc}", file=sys.stderr)
        return 1
    try:
        if moved:
            where = f"{args.mission}'s" if args.mission else "the default"
            print(f"ports {', '.join(map(str, taken))} ({where}) are in use: the vehicles "
                  "listen on free ports instead", flush=True)
            if args.mission:
                print("fly them with: executor fly PLAN " + " ".join(
                    f"--connect {s.name}={u}" for s, u in zip(specs, fleet.urls, strict=True)),
                    flush=True)
        for i, (spec, url) in enumerate(zip(specs, fleet.urls, strict=True)):
            lat, lon, alt = spec.home
            fp = fleet.signing_fingerprint(i)
            signed = f" signed {fp}" if fp else ""
            name = f" {spec.name}" if spec.name else ""
            print(f"sysid {spec.sysid} {spec.autopilot} {url} home {lat:.7f},{lon:.7f},"
                  f"{alt:.1f}{signed}{name}", flush=True)
        print(f"{len(specs)} vehicle(s) up at x{args.speedup:g}; Ctrl-C to stop", flush=True)
        while not stop:
            time.sleep(0.1)
            if not stop and not any(fleet.alive()):
                print("executor sitl: error: every vehicle exited", file=sys.stderr)
                return 1
    finally:
        fleet.stop()
    return 0
