"""The heading a vehicle flew, timed by its own clock (ATTITUDE ``time_boot_ms``), against the
setpoints streamed: the bench's view of :mod:`executor.analysis.vehicle_clock` (the method and
its maths are there; ``executor analyze`` uses the same on the plan and the setpoints)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from executor.analysis.vehicle_clock import heading_error, receive_delays, vehicle_heading
from executor.log.reader import FlightLog, read_flight_log

__all__ = ["heading_by_vehicle_clock", "receive_delays"]


def heading_by_vehicle_clock(path: str | Path, log: FlightLog | None = None
                             ) -> dict[str, dict[str, Any]]:
    """vehicle -> heading error median / max (degrees), time of the max (mission s) and the
    receive delay median / max (s) against every setpoint streamed from mission time 0 on,
    for every vehicle with ATTITUDE records and setpoints."""
    log = log if log is not None else read_flight_log(Path(path))
    if log.mission_start is None:
        return {}
    out: dict[str, dict[str, Any]] = {}
    for vid, v in log.vehicles.items():
        if len(v.setpoint_t) < 2 or len(v.t) < 2:
            continue
        vh = vehicle_heading(v)
        if vh is None:
            continue
        e = heading_error(vh, v.setpoint_t, v.setpoint_yaw, 0.0)
        if e is None:
            continue
        out[vid] = {"heading_median_deg": e.median_deg, "heading_max_deg": e.max_deg,
                    "heading_time_of_max": e.time_of_max, "delay_median": e.delay_median,
                    "delay_max": e.delay_max, "heading_offset_deg": math.degrees(vh.offset)}
    return out


def arrival_heading(summary: dict, key: str) -> float | None:
    """A vehicle summary's heading figure ``key`` (``heading_median_deg`` / ``heading_max_deg``)
    by arrival time: the analysis's own figure is on the vehicle's clock when the log has it
    (``heading_clock`` "vehicle"), with the arrival one beside it."""
    if summary.get("heading_clock") == "vehicle":
        return summary.get(key.replace("heading_", "heading_arrival_"))
    return summary.get(key)
