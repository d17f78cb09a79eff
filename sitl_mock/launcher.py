"""Launch a fleet of mock vehicles, one ``python -m sitl_mock`` process each.

    specs = [VehicleSpec(instance=i, sysid=i + 1, home=default_home(i)) for i in range(3)]
    with MockFleet(specs, speedup=5.0, base_port=15000) as fleet:
        fleet.urls  # ['udpin://127.0.0.1:15000', 'udpin://127.0.0.1:15001', ...]

Ports follow PX4's multi-instance SITL convention: instance i binds ``base_port + 40 + i`` and
talks to the ground station on ``base_port + i``. Children exit when the parent dies (they
poll ``os.getppid()`` against ``--parent-pid``), so a crashed test never leaks vehicles.
"""

from __future__ import annotations

import logging
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sitl_mock.cli import DEFAULT_BASE_PORT, default_home

log = logging.getLogger("sitl_mock.launcher")

__all__ = ["VehicleSpec", "MockFleet", "default_home"]


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle: 0-based instance, MAVLink system id, home (lat deg, lon deg, alt m AMSL)."""

    instance: int
    sysid: int
    home: tuple[float, float, float]
    autopilot: str = "px4"
    faults: str | os.PathLike | None = None
    gcs_port: int | None = None
    local_port: int | None = None
    extra_args: tuple[str, ...] = field(default=())  # further ``python -m sitl_mock`` flags


class MockFleet:
    """Start, address and stop a set of mock vehicles (a context manager)."""

    def __init__(
        self,
        specs: Sequence[VehicleSpec],
        speedup: float = 1.0,
        seed: int = 0,
        ready_delay: float = 3.0,
        base_port: int = DEFAULT_BASE_PORT,
        setpoint_log_dir: str | os.PathLike | None = None,
        log_dir: str | os.PathLike | None = None,
        extra_args: Sequence[str] = (),
        startup_timeout: float = 15.0,
    ) -> None:
        if not specs:
            raise ValueError("MockFleet needs at least one VehicleSpec")
        sysids = [s.sysid for s in specs]
        if len(set(sysids)) != len(sysids):
            raise ValueError(f"duplicate system ids: {sysids}")
        self.specs = list(specs)
        self.speedup = speedup
        self.seed = seed
        self.ready_delay = ready_delay
        self.base_port = base_port
        self.setpoint_log_dir = Path(setpoint_log_dir) if setpoint_log_dir else None
        self.log_dir = Path(log_dir) if log_dir else None
        self.extra_args = tuple(extra_args)
        self.startup_timeout = startup_timeout
        self.procs: list[subprocess.Popen] = []
        self._logs: list = []

    # ------------------------------------------------------------------ addressing
    def gcs_port(self, spec: VehicleSpec) -> int:
        return spec.gcs_port if spec.gcs_port is not None else self.base_port + spec.instance

    def local_port(self, spec: VehicleSpec) -> int:
        if spec.local_port is not None:
            return spec.local_port
        return self.base_port + 40 + spec.instance

    @property
    def urls(self) -> list[str]:
        """Ground-station URLs, one per vehicle, in spec order."""
        return [f"udpin://127.0.0.1:{self.gcs_port(s)}" for s in self.specs]

    def setpoint_log(self, spec: VehicleSpec) -> Path | None:
        if self.setpoint_log_dir is None:
            return None
        return self.setpoint_log_dir / f"setpoints_sys{spec.sysid}.log"

    def command_line(self, spec: VehicleSpec) -> list[str]:
        lat, lon, alt = spec.home
        cmd = [
            sys.executable, "-m", "sitl_mock",
            "--instance", str(spec.instance), "--sysid", str(spec.sysid),
            "--base-port", str(self.base_port),
            "--gcs-port", str(self.gcs_port(spec)), "--local-port", str(self.local_port(spec)),
            "--home", f"{lat:.9f},{lon:.9f},{alt:.3f}",
            "--autopilot", spec.autopilot, "--speedup", repr(float(self.speedup)),
            "--seed", str(self.seed), "--ready-delay", repr(float(self.ready_delay)),
            "--parent-pid", str(os.getpid()),
        ]
        if spec.faults is not None:
            cmd += ["--faults", os.fspath(spec.faults)]
        sp = self.setpoint_log(spec)
        if sp is not None:
            cmd += ["--setpoint-log", str(sp)]
        return cmd + list(self.extra_args) + list(spec.extra_args)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> MockFleet:
        """Spawn every vehicle and wait until each has bound its socket."""
        if self.procs:
            raise RuntimeError("fleet already started")
        if self.setpoint_log_dir is not None:
            self.setpoint_log_dir.mkdir(parents=True, exist_ok=True)
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            for spec in self.specs:
                stderr = None
                if self.log_dir is not None:
                    f = open(self.log_dir / f"sitl_sys{spec.sysid}.log", "w")  # noqa: SIM115
                    self._logs.append(f)
                    stderr = f
                proc = subprocess.Popen(
                    self.command_line(spec), stdout=subprocess.PIPE, stderr=stderr,
                    stdin=subprocess.DEVNULL, text=True, close_fds=True)
                self.procs.append(proc)
            deadline = time.monotonic() + self.startup_timeout
            for spec, proc in zip(self.specs, self.procs, strict=True):
                self._wait_ready(spec, proc, deadline)
        except BaseException:
            self.stop()
            raise
        log.info("fleet up: %s", ", ".join(self.urls))
        return self

    @staticmethod
    def _wait_ready(spec: VehicleSpec, proc: subprocess.Popen, deadline: float) -> None:
        assert proc.stdout is not None
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"vehicle sysid {spec.sysid} did not start in time")
            ready, _, _ = select.select([proc.stdout], [], [], min(left, 0.2))
            if ready:
                line = proc.stdout.readline()
                if line.startswith("READY"):
                    proc.stdout.close()
                    return
                if line == "":
                    code = proc.wait(timeout=5)
                    raise RuntimeError(f"vehicle sysid {spec.sysid} exited with code {code}")
            elif proc.poll() is not None:
                raise RuntimeError(
                    f"vehicle sysid {spec.sysid} exited with code {proc.returncode}")

    def alive(self) -> list[bool]:
        return [p.poll() is None for p in self.procs]

    def kill(self, index: int) -> None:
        """Kill one vehicle process outright (a hard crash of the whole autopilot)."""
        proc = self.procs[index]
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)

    def stop(self, timeout: float = 3.0) -> None:
        """SIGTERM every vehicle, wait up to ``timeout``, then SIGKILL the rest."""
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    proc.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for proc in self.procs:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        for proc in self.procs:
            if proc.stdout is not None and not proc.stdout.closed:
                proc.stdout.close()
        for f in self._logs:
            f.close()
        self._logs.clear()
        self.procs = []

    def __enter__(self) -> MockFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __del__(self) -> None:
        if getattr(self, "procs", None):
            self.stop(timeout=1.0)
