"""``executor dry-run plan.mcap``: fly a plan against one ``sitl_mock`` per vehicle.

Each vehicle i of the plan gets a mock of its flavour (``autopilot``) whose home is its mission
start projected to the ground, as a geodetic point: home = enu_to_geodetic(origin, (x, y, 0)).
The mock sends to the vehicle URL's port (``udpin://127.0.0.1:P``) and binds P + 40 (PX4's
multi-instance layout). At ``--speedup K`` the mocks' simulated time and the executor's clock
both run K times faster than the wall clock: the same flight, K times faster, same verdict.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import subprocess
import sys
import time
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

    def argv(self) -> list[str]:
        cmd = [sys.executable, "-m", "sitl_mock", "--instance", str(self.instance),
               "--sysid", str(self.sysid), "--autopilot", self.autopilot,
               "--home", ",".join(f"{c:.9f}" for c in self.home),
               "--gcs-port", str(self.gcs_port), "--local-port", str(self.local_port),
               "--speedup", f"{self.speedup:g}", "--parent-pid", str(os.getpid())]
        if self.faults:
            cmd += ["--faults", self.faults]
        if self.setpoint_log:
            cmd += ["--setpoint-log", self.setpoint_log]
        return cmd + list(self.extra)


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
    """Starts the mocks, waits for their READY line, and stops them (SIGTERM, then SIGKILL)."""

    def __init__(self, specs: list[MockSpec], ready_timeout: float = 15.0,
                 stderr: Any = None) -> None:
        self.specs = specs
        self.ready_timeout = ready_timeout
        self.procs: list[subprocess.Popen[bytes]] = []
        self._stderr = stderr

    def start(self) -> MockFleetProcesses:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for spec in self.specs:
            self.procs.append(subprocess.Popen(
                spec.argv(), stdout=subprocess.PIPE, stderr=self._stderr or subprocess.DEVNULL,
                stdin=subprocess.DEVNULL, env=env))
        deadline = time.monotonic() + self.ready_timeout
        for spec, proc in zip(self.specs, self.procs, strict=True):
            line = b""
            while not line.startswith(b"READY"):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or proc.poll() is not None:
                    self.stop()
                    raise RuntimeError(f"mock for {spec.vehicle_id} did not start "
                                       f"(exit {proc.poll()}; ports {spec.gcs_port}/"
                                       f"{spec.local_port})")
                ready, _, _ = select.select([proc.stdout], [], [], min(remaining, 0.5))
                if ready:
                    line = proc.stdout.readline()  # type: ignore[union-attr]
        return self

    def stop(self, timeout: float = 5.0) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for proc in self.procs:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()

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
