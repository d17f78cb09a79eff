"""How big a flight's log will be (:func:`estimate_log_bytes`), and whether the disk holds it
(:func:`log_space_problem`)."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


# ---- how big a flight's log will be ------------------------------------------------------------

# Mean encoded size (bytes, uncompressed) of each record, measured on dry-run logs of the
# wind-turbine mission (3 vehicles, sitl_mock PX4 and ArduPilot flavours, Ts = 0.05 s): the JSON
# of each MAVLink message as logged, the state / setpoint JSON and the protobuf pose / fix.
# Re-measured on the PX4 flavour: state 607 (the state grew), setpoint 499 (455
# before: +44 for the yaw rate in ENU and as the 11th NED value; 474 + 44 kept for both
# flavours), drag 80 at 1 Hz (within OTHER_BYTES_PER_S).
RECORD_BYTES = {
    "state": 607, "pose": 74, "setpoint": 518, "fix": 70,
    "HEARTBEAT": 166, "LOCAL_POSITION_NED": 227, "ATTITUDE": 239, "EXTENDED_SYS_STATE": 100,
    "GLOBAL_POSITION_INT": 202, "SYS_STATUS": 541, "BATTERY_STATUS": 410,
    "HOME_POSITION": 262, "ESTIMATOR_STATUS": 366, "POSITION_TARGET_LOCAL_NED": 400,
    "GPS_RAW_INT": 308, "VFR_HUD": 150, "EKF_STATUS_REPORT": 250,
}
# messages the autopilots send unasked (ack, text, timesync, ...) and the 1 Hz link record, per
# vehicle and second (measured: 0.4-0.5 kB/s), and the derived live-view topics (tracking,
# trail, robustness: executor.live) per vehicle and second
OTHER_BYTES_PER_S = 600
VIEW_BYTES_PER_S = 3000
# zstd output / input on those logs: 0.39 (PX4 flavour) and 0.39 (ArduPilot); rounded up so
# that the estimate does not undershoot on other traffic
COMPRESSION = 0.5
# vehicle seconds a flight logs beyond its horizon: connect, preflight, takeoff and transit to
# the first samples, the home hold, the landing and the disarm (measured 10-13 s on the mocks;
# real vehicles land slower)
LOG_OVERHEAD_S = 60.0


@dataclass(frozen=True)
class LogSizeEstimate:
    """Bytes a flight's log is expected to take (see :func:`estimate_log_bytes`)."""

    vehicles: int
    seconds: float  # vehicle seconds logged (horizon + LOG_OVERHEAD_S)
    bytes_per_vehicle_second: float  # on disk (compressed)
    plan_bytes: int  # the embedded plan (compressed)

    @property
    def total(self) -> int:
        return int(self.plan_bytes + self.vehicles * self.seconds
                   * self.bytes_per_vehicle_second)

    def describe(self) -> str:
        return (f"{_mb(self.total)} ({self.vehicles} vehicles x {self.seconds:.0f} s x "
                f"{self.bytes_per_vehicle_second / 1e3:.1f} kB/s + plan "
                f"{_mb(self.plan_bytes)})")


def _mb(n: float) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n / 1e3:.0f} kB"


def estimate_log_bytes(mission: Any, overhead_s: float = LOG_OVERHEAD_S) -> LogSizeEstimate:
    """The log size of a flight of ``mission``: vehicles × (horizon + overhead) × the bytes per
    vehicle-second of the records logged at the rates the driver asks for at this Ts
    (:func:`vehicles.driver.telemetry_rates`: position, heartbeat and setpoints at 1/Ts, ...)
    × :data:`COMPRESSION`, plus the embedded plan (its samples as JSON, compressed)."""
    from vehicles.driver import MSG, telemetry_rates

    ts = float(mission.ts)
    names = {msg_id: name for name, msg_id in MSG.items()}
    per_s = 0.0
    for msg_id, hz in telemetry_rates(ts).items():
        name = names.get(msg_id)
        if name is not None and hz > 0:
            per_s += hz * RECORD_BYTES.get(name, 300)
    position_hz = telemetry_rates(ts).get(MSG["LOCAL_POSITION_NED"], 1.0 / ts)
    global_hz = telemetry_rates(ts).get(MSG["GLOBAL_POSITION_INT"], 0.0)
    per_s += position_hz * (RECORD_BYTES["state"] + RECORD_BYTES["pose"])
    per_s += global_hz * RECORD_BYTES["fix"]
    per_s += (1.0 / ts) * RECORD_BYTES["setpoint"]
    per_s += OTHER_BYTES_PER_S + VIEW_BYTES_PER_S
    samples = int(round(mission.horizon / ts)) + 1
    # ~40 bytes of JSON per number: t, p, v, a, yaw (11 numbers) per sample and vehicle
    plan_raw = 30_000 + len(mission.vehicles) * samples * 11 * 20
    return LogSizeEstimate(len(mission.vehicles), float(mission.horizon) + overhead_s,
                           per_s * COMPRESSION, int(plan_raw * COMPRESSION))


def free_bytes(path: str | Path) -> int | None:
    """Bytes available to this user on the file system that holds ``path`` (its folder if it
    does not exist yet); None if that cannot be asked."""
    p = Path(path)
    for candidate in (p, p.parent if str(p.parent) else Path(".")):
        try:
            st = os.statvfs(candidate)
        except OSError:
            continue
        return int(st.f_bavail) * int(st.f_frsize)
    return None


def log_space_problem(path: str | Path, mission: Any, factor: float = 2.0,
                      already_written: int = 0) -> str | None:
    """One line if the file system of ``path`` has less than ``factor`` × the estimated log
    size of a flight of ``mission`` free (less what is already written), else None."""
    estimate = estimate_log_bytes(mission)
    free = free_bytes(path)
    if free is None:
        return None
    need = factor * max(0, estimate.total - already_written)
    if free < need:
        return (f"flight log {path}: {_mb(free)} free, less than {factor:g} x the "
                f"{estimate.describe()} this flight's log is estimated at")
    return None
