"""Launch a fleet of mock vehicles, one ``python -m sitl_mock`` process each.

    specs = [VehicleSpec(instance=i, sysid=i + 1, home=default_home(i)) for i in range(3)]
    with MockFleet(specs, speedup=5.0, base_port=15000) as fleet:
        fleet.urls  # ['udpin://127.0.0.1:15000', 'udpin://127.0.0.1:15001', ...]

Ports follow PX4's multi-instance SITL convention: instance i binds ``base_port + 40 + i`` and
talks to the ground station on ``base_port + i``; a spec with ``tcp_port`` serves MAVLink as a
TCP server there instead (``tcp://127.0.0.1:PORT``, as ArduPilot SITL's 5760). Each vehicle runs
in its own session (``start_new_session``): a terminal's Ctrl-C goes to the ground station, which
lands them, not to the simulated vehicles. Children exit when the parent dies (they poll
``os.getppid()`` against ``--parent-pid``), so a crashed test never leaks vehicles.

Everything that can be wrong with the inputs (speed-up, fault files, signing keys, parameter
names and values, homes, ports) is checked once by :meth:`MockFleet.validate` before any
process starts; a problem raises :class:`FleetConfigError` with one line naming the vehicle,
file or option.
"""

from __future__ import annotations

import logging
import math
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sitl_mock import fleet_lock
from sitl_mock.cli import DEFAULT_BASE_PORT, MAX_SPEEDUP, default_home

log = logging.getLogger("sitl_mock.launcher")

__all__ = ["VehicleSpec", "MockFleet", "FleetConfigError", "default_home"]


class FleetConfigError(ValueError, RuntimeError):
    """Bad fleet input, found before any vehicle started (one line)."""


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle: 0-based instance, MAVLink system id, home (lat deg, lon deg, alt m AMSL).

    ``gcs_port`` / ``local_port`` override the PX4 port layout (``gcs_port=0``: the vehicle
    stays silent until a ground station talks to ``local_port``); ``tcp_port`` serves MAVLink on
    TCP instead of UDP; ``signing_key`` (a K1 key file) makes the vehicle sign and accept only
    signed packets; ``params`` are set at start; ``name`` appears in error messages.
    """

    instance: int
    sysid: int
    home: tuple[float, float, float]
    autopilot: str = "px4"
    faults: str | os.PathLike | None = None
    gcs_port: int | None = None
    local_port: int | None = None
    extra_args: tuple[str, ...] = field(default=())  # further ``python -m sitl_mock`` flags
    tcp_port: int | None = None
    signing_key: str | os.PathLike | None = None
    params: Mapping[str, float] = field(default_factory=dict)
    name: str | None = None

    @property
    def label(self) -> str:
        return self.name or f"sysid {self.sysid}"


class MockFleet:
    """Start, address and stop a set of mock vehicles (a context manager).

    ``ready_delay`` None keeps each flavour's own (PX4 7 s, ArduPilot 3 s); ``state_dir`` is
    where vehicles keep their signing key across restarts (None: a temporary directory removed
    by :meth:`stop`); ``signing_key`` applies to every vehicle without its own.
    """

    def __init__(
        self,
        specs: Sequence[VehicleSpec],
        speedup: float = 1.0,
        seed: int = 0,
        ready_delay: float | None = None,
        base_port: int = DEFAULT_BASE_PORT,
        setpoint_log_dir: str | os.PathLike | None = None,
        log_dir: str | os.PathLike | None = None,
        extra_args: Sequence[str] = (),
        startup_timeout: float = 15.0,
        signing_key: str | os.PathLike | None = None,
        state_dir: str | os.PathLike | None = None,
        params: Mapping[str, float] | None = None,
        lockstep: bool = False,
    ) -> None:
        if not specs:
            raise FleetConfigError("MockFleet needs at least one VehicleSpec")
        sysids = [s.sysid for s in specs]
        if len(set(sysids)) != len(sysids):
            raise FleetConfigError(f"duplicate system ids: {sysids}")
        self.specs = list(specs)
        self.speedup = speedup
        self.seed = seed
        self.ready_delay = ready_delay
        self.base_port = base_port
        self.setpoint_log_dir = Path(setpoint_log_dir) if setpoint_log_dir else None
        self.log_dir = Path(log_dir) if log_dir else None
        self.extra_args = tuple(extra_args)
        self.startup_timeout = startup_timeout
        self.signing_key = signing_key
        self.state_dir = Path(state_dir) if state_dir else None
        self.params = dict(params or {})
        self.procs: list[subprocess.Popen] = []
        self.ready_lines: list[str] = []  # each vehicle's READY line (url, signing key)
        self._logs: list = []
        self._tmp_state: str | None = None
        self._validated = False
        self._slot = False  # holds a fleet_lock slot (parallel test workers)
        #: with ``lockstep``: the fleet's lockstep file (sitl_mock.lockstep) from start() to
        #: stop(); a ground station that joins it (FlightOptions.lockstep) and the vehicles
        #: hold for each other instead of failing safe when one of them is descheduled
        self.lockstep = lockstep
        self.lockstep_path: Path | None = None

    # ------------------------------------------------------------------ addressing
    def gcs_port(self, spec: VehicleSpec) -> int:
        return spec.gcs_port if spec.gcs_port is not None else self.base_port + spec.instance

    def local_port(self, spec: VehicleSpec) -> int:
        if spec.local_port is not None:
            return spec.local_port
        return self.base_port + 40 + spec.instance

    def url(self, spec: VehicleSpec) -> str:
        if spec.tcp_port is not None:
            return f"tcp://127.0.0.1:{spec.tcp_port}"
        if self.gcs_port(spec) == 0:
            return f"udpout://127.0.0.1:{self.local_port(spec)}"
        return f"udpin://127.0.0.1:{self.gcs_port(spec)}"

    @property
    def urls(self) -> list[str]:
        """Ground-station URLs, one per vehicle, in spec order."""
        return [self.url(s) for s in self.specs]

    def setpoint_log(self, spec: VehicleSpec) -> Path | None:
        if self.setpoint_log_dir is None:
            return None
        return self.setpoint_log_dir / f"setpoints_sys{spec.sysid}.log"

    def key_of(self, spec: VehicleSpec) -> str | os.PathLike | None:
        return spec.signing_key if spec.signing_key is not None else self.signing_key

    def state_file(self, spec: VehicleSpec) -> Path:
        base = self.state_dir if self.state_dir is not None else Path(self._state_tmp())
        port = spec.tcp_port if spec.tcp_port is not None else self.local_port(spec)
        return base / f"sys{spec.sysid}-port{port}.json"

    def _state_tmp(self) -> str:
        if self._tmp_state is None:
            self._tmp_state = tempfile.mkdtemp(prefix="sitl_mock_state_")
        return self._tmp_state

    def command_line(self, spec: VehicleSpec) -> list[str]:
        lat, lon, alt = spec.home
        cmd = [
            sys.executable, "-m", "sitl_mock",
            "--instance", str(spec.instance), "--sysid", str(spec.sysid),
            "--base-port", str(self.base_port),
            "--gcs-port", str(self.gcs_port(spec)), "--local-port", str(self.local_port(spec)),
            # one argument: a negative latitude must not look like an option
            f"--home={lat:.9f},{lon:.9f},{alt:.3f}",
            "--autopilot", spec.autopilot, "--speedup", repr(float(self.speedup)),
            "--seed", str(self.seed), "--parent-pid", str(os.getpid()),
            "--state-file", str(self.state_file(spec)),
        ]
        if self.ready_delay is not None:
            cmd += ["--ready-delay", repr(float(self.ready_delay))]
        if spec.tcp_port is not None:
            cmd += ["--tcp", str(spec.tcp_port)]
        if spec.faults is not None:
            cmd += ["--faults", os.fspath(spec.faults)]
        key = self.key_of(spec)
        if key is not None:
            cmd += ["--signing-key", os.fspath(key)]
        for name, value in {**self.params, **dict(spec.params)}.items():
            cmd += ["--param", f"{name}={value!r}"]
        sp = self.setpoint_log(spec)
        if sp is not None:
            cmd += ["--setpoint-log", str(sp)]
        if self.lockstep_path is not None:
            cmd += ["--lockstep", str(self.lockstep_path)]
        return cmd + list(self.extra_args) + list(spec.extra_args)

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check every input once, before anything starts; raises :class:`FleetConfigError`."""
        from sitl_mock.faults import FaultError, FaultSchedule
        from sitl_mock.params import ParamError, check_assignments
        from sitl_mock.signing import SigningError, read_key_file

        k = self.speedup
        if isinstance(k, bool) or not isinstance(k, int | float) or not math.isfinite(k) \
                or not 0 < k <= MAX_SPEEDUP:
            raise FleetConfigError(f"--speedup: {k!r} must be a finite number in "
                                   f"(0, {MAX_SPEEDUP:g}]")
        if self.ready_delay is not None and not (
                math.isfinite(self.ready_delay) and self.ready_delay >= 0):
            raise FleetConfigError(f"--ready-delay: {self.ready_delay!r} must be >= 0")
        checked_faults: set[str] = set()
        checked_keys: set[str] = set()
        ports: dict[tuple[str, int], str] = {}
        for spec in self.specs:
            who = spec.label
            if spec.autopilot not in ("px4", "ardupilot"):
                raise FleetConfigError(f"{who}: autopilot must be px4 or ardupilot, not "
                                       f"{spec.autopilot!r}")
            if not 1 <= spec.sysid <= 255:
                raise FleetConfigError(f"{who}: sysid {spec.sysid} not in 1..255")
            lat, lon, alt = spec.home
            if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
                raise FleetConfigError(f"{who}: home {spec.home} out of range")
            if spec.faults is not None and os.fspath(spec.faults) not in checked_faults:
                try:
                    FaultSchedule.load(spec.faults)
                except FaultError as exc:
                    raise FleetConfigError(str(exc)) from None
                checked_faults.add(os.fspath(spec.faults))
            key = self.key_of(spec)
            if key is not None and os.fspath(key) not in checked_keys:
                try:
                    read_key_file(key)
                except SigningError as exc:
                    raise FleetConfigError(str(exc)) from None
                checked_keys.add(os.fspath(key))
            try:
                check_assignments(spec.autopilot, {**self.params, **dict(spec.params)})
            except ParamError as exc:
                raise FleetConfigError(f"{who}: {exc}") from None
            used = [("tcp", spec.tcp_port)] if spec.tcp_port is not None else \
                [("udp", self.local_port(spec))] + \
                ([("udp", self.gcs_port(spec))] if self.gcs_port(spec) else [])
            for proto, port in used:
                if not 1 <= port <= 65535:
                    raise FleetConfigError(f"{who}: port {port} out of range")
                other = ports.get((proto, port))
                if other is not None:
                    raise FleetConfigError(f"{who}: {proto} port {port} already used by "
                                           f"{other}")
                ports[(proto, port)] = who
        self._validated = True

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> MockFleet:
        """Validate, spawn every vehicle and wait until each has bound its socket."""
        if self.procs:
            raise RuntimeError("fleet already started")
        self.validate()
        if self.setpoint_log_dir is not None:
            self.setpoint_log_dir.mkdir(parents=True, exist_ok=True)
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self._slot = fleet_lock.acquire(len(self.specs))
        try:
            if self.lockstep and self.lockstep_path is None:
                from sitl_mock.lockstep import create_file

                self.lockstep_path = create_file(self.speedup)
            for spec in self.specs:
                stderr = None
                if self.log_dir is not None:
                    f = open(self.log_dir / f"sitl_sys{spec.sysid}.log", "w")  # noqa: SIM115
                    self._logs.append(f)
                    stderr = f
                # its own session: a terminal's Ctrl-C (SIGINT to the foreground process
                # group) reaches the ground station, which lands the vehicles, and never the
                # simulated vehicles themselves; they stop on stop() or when we die
                proc = subprocess.Popen(
                    self.command_line(spec), stdout=subprocess.PIPE, stderr=stderr,
                    stdin=subprocess.DEVNULL, text=True, close_fds=True,
                    start_new_session=True)
                self.procs.append(proc)
            deadline = time.monotonic() + self.startup_timeout
            self.ready_lines = [self._wait_ready(spec, proc, deadline)
                                for spec, proc in zip(self.specs, self.procs, strict=True)]
        except BaseException:
            self.stop()
            raise
        log.info("fleet up: %s", ", ".join(self.urls))
        return self

    def signing_fingerprint(self, index: int) -> str | None:
        """The fingerprint of the key vehicle ``index`` signs with (given or stored), or None."""
        if index >= len(self.ready_lines):
            return None
        for word in self.ready_lines[index].split():
            if word.startswith("signing="):
                return word.split("=", 1)[1]
        return None

    @staticmethod
    def _wait_ready(spec: VehicleSpec, proc: subprocess.Popen, deadline: float) -> str:
        assert proc.stdout is not None
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"vehicle {spec.label} did not start in time")
            ready, _, _ = select.select([proc.stdout], [], [], min(left, 0.2))
            if ready:
                line = proc.stdout.readline()
                if line.startswith("READY"):
                    proc.stdout.close()
                    return line.strip()
                if line == "":
                    code = proc.wait(timeout=5)
                    raise RuntimeError(f"vehicle {spec.label} exited with code {code}")
            elif proc.poll() is not None:
                raise RuntimeError(f"vehicle {spec.label} exited with code {proc.returncode}")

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
        if self._tmp_state is not None:
            shutil.rmtree(self._tmp_state, ignore_errors=True)
            self._tmp_state = None
        if self.lockstep_path is not None:
            self.lockstep_path.unlink(missing_ok=True)
            self.lockstep_path = None
        if self._slot:
            self._slot = False
            fleet_lock.release()

    def __enter__(self) -> MockFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __del__(self) -> None:
        if getattr(self, "procs", None):
            self.stop(timeout=1.0)
