"""The heading a vehicle flew, timed by its own clock: ATTITUDE's ``time_boot_ms`` against the
setpoints streamed, free of the ground station's receive delay.

The flight log's state samples carry the last ATTITUDE *received* and are stamped when the
executor processed it; a starved ground station (a loaded 2-core machine) receives a burst of
samples 0.1–0.6 s late, which in a 60°/s turn reads as 6–36° of heading error the vehicle never
flew. Every ATTITUDE is also logged raw, with the vehicle's boot time b_i and the receive time
r_i (mission seconds). The delay d_i = r_i − b_i − c(r_i) is ≥ 0, with c the clock offset,
linear in time (a SITL clock runs ~0.7 % off the wall clock under load): c is the lower
envelope of r_i − b_i, fitted as a line through the minima of 2-s windows and lowered until no
d_i is negative (the least delay itself is not observable and counts as 0: a few ms on
loopback). The sample was taken at r_i − d_i; its heading

    ψ_i = π/2 − ψ_ned,i + h     (h: the frame's heading offset, read off the state samples)

is compared with the streamed setpoints' unwrapped heading interpolated at that time:
e_i = |wrap(ψ_i − ψ*(r_i − d_i))| over mission time ≥ 0.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from executor.log.reader import FlightLog, _messages_in_file_order, read_flight_log

WINDOW = 2.0  # s, the windows whose minima the clock-offset line goes through


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + np.pi, 2.0 * np.pi) - np.pi


def attitude_records(path: Path, mission_start: float) -> dict[str, np.ndarray]:
    """vehicle -> (N, 3) [receive time (mission s), boot time (s), ψ_ned] of every ATTITUDE."""
    out: dict[str, list[tuple[float, float, float]]] = {}
    with open(path, "rb") as f:
        try:
            for topic, _enc, payload in _messages_in_file_order(f):
                if not topic.endswith("/mavlink/ATTITUDE"):
                    continue
                d = json.loads(payload)
                if d.get("t") is None or d.get("time_boot_ms") is None:
                    continue
                out.setdefault(topic.split("/")[2], []).append(
                    (float(d["t"]) - mission_start, d["time_boot_ms"] / 1000.0, float(d["yaw"])))
        except Exception:  # noqa: BLE001 - a cut log: what was read is kept
            pass
    return {vid: np.asarray(rows, float) for vid, rows in out.items() if len(rows) >= 3}


def receive_delays(recv: np.ndarray, boot: np.ndarray) -> np.ndarray:
    """d_i ≥ 0: each sample's delay above the clock-offset line (module docstring)."""
    gap = recv - boot
    edges = np.arange(recv.min(), recv.max() + WINDOW, WINDOW)
    xs, ys = [], []
    for a in edges:
        m = (recv >= a) & (recv < a + WINDOW)
        if m.any():
            i = int(np.argmin(np.where(m, gap, np.inf)))
            xs.append(recv[i])
            ys.append(gap[i])
    if len(xs) >= 2:
        slope, icpt = np.polyfit(xs, ys, 1)
    else:
        slope, icpt = 0.0, float(gap.min())
    line = icpt + slope * recv
    line -= max(0.0, float(np.max(line - gap)))
    return gap - line


def heading_by_vehicle_clock(path: str | Path, log: FlightLog | None = None
                             ) -> dict[str, dict[str, Any]]:
    """vehicle -> heading error median / max (degrees), time of the max (mission s) and the
    receive delay median / max (s), for every vehicle with ATTITUDE records and setpoints."""
    path = Path(path)
    log = log if log is not None else read_flight_log(path)
    if log.mission_start is None:
        return {}
    out: dict[str, dict[str, Any]] = {}
    for vid, rec in attitude_records(path, log.mission_start).items():
        v = log.vehicles.get(vid)
        if v is None or len(v.setpoint_t) < 2 or len(v.t) < 2:
            continue
        recv, boot, ned = rec[:, 0], rec[:, 1], rec[:, 2]
        delay = receive_delays(recv, boot)
        enu = np.pi / 2 - ned
        # the frame's heading offset: each state sample holds the last record received
        k = np.clip(np.searchsorted(recv, v.t, side="right") - 1, 0, len(recv) - 1)
        h = float(np.median(_wrap(np.asarray(v.yaw, float) - enu[k])))
        when = recv - delay
        ref_t, ref = v.setpoint_t, np.unwrap(v.setpoint_yaw)
        m = (when >= max(0.0, ref_t[0])) & (when <= ref_t[-1])
        if not m.any():
            continue
        err = np.degrees(np.abs(_wrap(enu[m] + h - np.interp(when[m], ref_t, ref))))
        i = int(np.argmax(err))
        out[vid] = {"heading_median_deg": float(np.median(err)),
                    "heading_max_deg": float(err[i]), "heading_time_of_max": float(when[m][i]),
                    "delay_median": float(np.median(delay[m])),
                    "delay_max": float(np.max(delay[m])),
                    "heading_offset_deg": math.degrees(h)}
    return out
