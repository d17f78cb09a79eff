"""``executor sitl``: start N mock vehicles on loopback UDP and print their ground-station URLs.

Vehicle i (0-based) is system id i + 1, binds 127.0.0.1:(base+40+i) and talks to the ground
station on 127.0.0.1:(base+i), as PX4's multi-instance SITL does. Homes are ``--spacing``
metres apart eastwards from ``--home``. Runs until Ctrl-C or SIGTERM, then stops them all.
"""

from __future__ import annotations

import argparse

NAME = "sitl"
HELP = "start N mock PX4/ArduPilot vehicles (sitl_mock) and print their URLs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sitl_mock.cli import DEFAULT_HOME, HOME_SPACING_M, add_fleet_arguments, parse_home

    parser.add_argument("--count", type=int, default=1, help="number of vehicles")
    parser.add_argument("--home", type=parse_home, default=DEFAULT_HOME, metavar="LAT,LON,ALT",
                        help="home of vehicle 0 (default PX4's SITL home)")
    parser.add_argument("--spacing", type=float, default=HOME_SPACING_M, metavar="M",
                        help="distance between consecutive homes, eastwards (m)")
    add_fleet_arguments(parser)
    parser.add_argument("--setpoint-log-dir", metavar="DIR",
                        help="write setpoints_sys<N>.log per vehicle into DIR")
    parser.add_argument("--log-dir", metavar="DIR", help="per-vehicle stderr logs")


def run(args: argparse.Namespace) -> int:
    import signal
    import sys
    import threading

    from sitl_mock.cli import default_home
    from sitl_mock.faults import FaultError, FaultSchedule
    from sitl_mock.launcher import MockFleet, VehicleSpec

    if not 1 <= args.count <= 200:
        print(f"executor sitl: --count: must be in 1..200, not {args.count}", file=sys.stderr)
        return 2
    if not 1024 <= args.base_port <= 65535 - 40 - args.count:
        print(f"executor sitl: --base-port: {args.base_port} out of range", file=sys.stderr)
        return 2
    if args.faults:
        try:
            FaultSchedule.load(args.faults)  # validate once, before spawning anything
        except FaultError as exc:
            print(f"executor sitl: {exc}", file=sys.stderr)
            return 2
    extra: list[str] = []
    for flag in ("wind", "packet_loss", "latency"):
        value = getattr(args, flag)
        if value:
            extra += [f"--{flag.replace('_', '-')}", value]
    for flag in ("gust", "push", "link_cut"):
        for value in getattr(args, flag) or []:
            extra += [f"--{flag.replace('_', '-')}", value]
    if args.crash_at is not None:
        extra += ["--crash-at", repr(args.crash_at)]
    specs = [VehicleSpec(i, i + 1, default_home(i, args.home, args.spacing),
                         autopilot=args.autopilot, faults=args.faults)
             for i in range(args.count)]
    fleet = MockFleet(specs, speedup=args.speedup, seed=args.seed,
                      ready_delay=args.ready_delay, base_port=args.base_port,
                      setpoint_log_dir=args.setpoint_log_dir, log_dir=args.log_dir,
                      extra_args=extra)
    stop = threading.Event()

    def on_signal(*_: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        fleet.start()
    except (RuntimeError, TimeoutError) as exc:
        print(f"executor sitl: {exc}", file=sys.stderr)
        return 1
    try:
        for spec, url in zip(specs, fleet.urls, strict=True):
            lat, lon, alt = spec.home
            print(f"sysid {spec.sysid} {spec.autopilot} {url} home {lat:.7f},{lon:.7f},"
                  f"{alt:.1f}", flush=True)
        print(f"{args.count} vehicle(s) up at x{args.speedup:g}; Ctrl-C to stop", flush=True)
        while not stop.wait(0.5):
            if not any(fleet.alive()):
                print("executor sitl: every vehicle exited", file=sys.stderr)
                return 1
    finally:
        fleet.stop()
    return 0
