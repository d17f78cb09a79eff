"""``executor dry-run plan.mcap``: fly a plan against one ``sitl_mock`` per vehicle.

Each vehicle i of the plan gets a mock of its flavour (``autopilot``) whose home is its mission
start projected to the ground, as a geodetic point: home = enu_to_geodetic(origin, (x, y, 0)).
The mock sends to the vehicle URL's port (``udpin://127.0.0.1:P``) and binds P + 40 (PX4's
multi-instance layout). At ``--speedup K`` the mocks' simulated time and the executor's clock
both run K times faster than the wall clock: the same flight, K times faster, same verdict.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from executor.commands.fly import (
    EXIT_BAD_INPUT,
    BadInput,
    add_flight_arguments,
    check_plan,
    fly,
    load_plan,
)

NAME = "dry-run"
HELP = "fly a plan against simulated vehicles (one sitl_mock per vehicle)"
LOCAL_PORT_OFFSET = 40


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("plan", help="plan file (plan.mcap)")
    add_flight_arguments(p)
    p.add_argument("--faults", action="append", default=[], metavar="[ID=]FILE",
                   help="sitl_mock faults YAML for every vehicle, or ID=FILE for one")
    p.add_argument("--mock-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for every mock (e.g. --mock-arg=--wind=0,1,0)")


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


def mock_specs(plan: Any, speedup: float = 1.0, urls: dict[str, str] | None = None,
               faults: dict[str, str] | None = None, ground_z: float = 0.0) -> list[MockSpec]:
    """One :class:`MockSpec` per vehicle of ``plan`` (see the module docstring)."""
    from vehicles.frames import enu_to_geodetic
    from vehicles.link import parse_url

    urls = urls or {}
    faults = faults or {}
    m = plan.mission
    specs = []
    for i, v in enumerate(m.vehicles):
        url = urls.get(v.id, v.url)
        a = parse_url(url)
        if a.scheme != "udpin" or a.host not in ("127.0.0.1", "localhost", "0.0.0.0"):
            raise BadInput(f"mission.vehicles[{i}].url: {url!r}: a dry run needs "
                           "udpin://127.0.0.1:PORT")
        home = enu_to_geodetic(m.world.origin, (v.start[0], v.start[1], ground_z))
        specs.append(MockSpec(v.id, i, v.sysid or i + 1, v.autopilot,
                              (home.lat, home.lon, home.alt), a.port,
                              a.port + LOCAL_PORT_OFFSET, speedup,
                              faults.get(v.id, faults.get("*"))))
    return specs


class MockFleetProcesses:
    """The plan's mocks, started, awaited (READY) and stopped by
    :class:`sitl_mock.launcher.MockFleet` — one process per :class:`MockSpec`."""

    def __init__(self, specs: list[MockSpec], ready_timeout: float = 15.0,
                 stderr: Any = None) -> None:
        from sitl_mock.launcher import MockFleet, VehicleSpec

        speedups = {s.speedup for s in specs}
        if len(speedups) != 1:
            raise ValueError(f"one speedup for every mock, not {sorted(speedups)}")
        self.specs = specs
        vehicles = [
            VehicleSpec(instance=s.instance, sysid=s.sysid, home=s.home, autopilot=s.autopilot,
                        faults=s.faults, gcs_port=s.gcs_port, local_port=s.local_port,
                        extra_args=tuple(s.extra) + (("--setpoint-log", s.setpoint_log)
                                                     if s.setpoint_log else ()))
            for s in specs
        ]
        self.fleet = MockFleet(vehicles, speedup=speedups.pop(), startup_timeout=ready_timeout)

    def start(self) -> MockFleetProcesses:
        try:
            self.fleet.start()
        except (TimeoutError, RuntimeError) as exc:
            ports = ", ".join(f"{s.vehicle_id} {s.gcs_port}/{s.local_port}" for s in self.specs)
            raise RuntimeError(f"mock vehicles did not start ({exc}; ports {ports})") from None
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self.fleet.stop(timeout)

    def __enter__(self) -> MockFleetProcesses:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _faults(items: list[str], plan: Any) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        vid, sep, path = item.partition("=")
        if not sep:
            vid, path = "*", item
        elif vid not in plan.mission.vehicle_ids:
            raise BadInput(f"--faults: unknown vehicle {vid!r} (the plan has "
                           f"{', '.join(plan.mission.vehicle_ids)})")
        if not Path(path).is_file():
            raise BadInput(f"--faults: {path}: cannot read: no such file")
        out[vid] = path
    return out


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    console = Console(highlight=False)
    try:
        plan = load_plan(args.plan)
        check_plan(plan, args.plan, {})
        if not args.speedup > 0:
            raise BadInput(f"--speedup: must be positive, not {args.speedup}")
        specs = mock_specs(plan, args.speedup, faults=_faults(args.faults, plan))
        for s in specs:
            s.extra = list(args.mock_arg)
    except BadInput as exc:
        print(f"executor dry-run: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    console.print(f"starting {len(specs)} mock vehicle(s) at x{args.speedup:g}: " + ", ".join(
        f"{s.vehicle_id} ({s.autopilot}, udpin://127.0.0.1:{s.gcs_port})" for s in specs))
    fleet = MockFleetProcesses(specs)
    try:
        fleet.start()
    except RuntimeError as exc:
        console.print(f"[bold red]✗[/] {exc}")
        return 1
    try:
        return fly(plan, args, None)
    except BadInput as exc:
        print(f"executor dry-run: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        fleet.stop()
