"""Heading as the vehicle timed it: ATTITUDE's ``time_boot_ms`` instead of the time the ground
station received it.

The state samples of a flight log carry the last ATTITUDE *received*, stamped when the executor
processed it; a starved ground station (a loaded 2-core machine) receives bursts of samples
0.1–0.6 s late, which in a 60°/s turn reads as 6–36° of heading error the vehicle never flew.
Every ATTITUDE is also logged raw (:attr:`executor.log.reader.VehicleLog.attitude`) with the
vehicle's boot time b_i and the receive time r_i (mission s). The delay

    d_i = r_i − b_i − c(r_i) ≥ 0

with c the clock offset, linear in time (a SITL clock runs ~0.7 % off the wall clock under
load): c is the lower envelope of r_i − b_i, a line through the minima of 2-s windows lowered
until no d_i is negative (the least delay itself is not observable and counts as 0: a few ms
on loopback). The sample was taken at w_i = r_i − d_i; its heading (mission ENU)

    ψ_i = π/2 − ψ_ned,i + h      (h: the frame's heading offset, read off the state samples)

is compared with the reference's unwrapped heading at that time: e_i = |wrap(ψ_i − ψ*(w_i))|.
The same line times any other message stamped on the boot clock (ODOMETRY ``time_usec``,
DISTANCE_SENSOR ``time_boot_ms``): w = b + c(r).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WINDOW = 2.0  # s, the windows whose minima the clock-offset line goes through
MIN_SAMPLES = 3


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles into [−π, π)."""
    return np.remainder(np.asarray(a, float) + np.pi, 2.0 * np.pi) - np.pi


def clock_line(recv: np.ndarray, boot: np.ndarray) -> tuple[float, float]:
    """(slope, intercept) of c(r) = intercept + slope·r, the lower envelope of r − b (module
    docstring)."""
    recv, boot = np.asarray(recv, float), np.asarray(boot, float)
    gap = recv - boot
    xs, ys = [], []
    for a in np.arange(recv.min(), recv.max() + WINDOW, WINDOW):
        m = (recv >= a) & (recv < a + WINDOW)
        if m.any():
            i = int(np.argmin(np.where(m, gap, np.inf)))
            xs.append(recv[i])
            ys.append(gap[i])
    if len(xs) >= 2 and np.ptp(xs) > 0:
        slope, icpt = (float(c) for c in np.polyfit(xs, ys, 1))
    else:
        slope, icpt = 0.0, float(gap.min())
    icpt -= max(0.0, float(np.max(icpt + slope * recv - gap)))
    return slope, icpt


def receive_delays(recv: np.ndarray, boot: np.ndarray) -> np.ndarray:
    """d_i ≥ 0: each sample's delay above the clock-offset line."""
    slope, icpt = clock_line(recv, boot)
    return np.asarray(recv, float) - np.asarray(boot, float) - (icpt + slope * np.asarray(recv))


def boot_to_mission(boot: np.ndarray, line: tuple[float, float]) -> np.ndarray:
    """Mission time of boot-clock stamps b: w = b + c(w), c(r) = icpt + slope·r solved for w."""
    slope, icpt = line
    return (np.asarray(boot, float) + icpt) / (1.0 - slope)


@dataclass(frozen=True)
class VehicleHeading:
    """One vehicle's ATTITUDE on its own clock: ``when`` (mission s, as sampled), ``psi``
    (mission ENU, rad, the frame's offset applied), the clock line, the receive delays."""

    when: np.ndarray
    psi: np.ndarray
    yawspeed: np.ndarray
    boot: np.ndarray
    delay: np.ndarray
    line: tuple[float, float]
    offset: float  # h (rad)


def vehicle_heading(vlog: object) -> VehicleHeading | None:
    """The vehicle's ATTITUDE records on its own clock, or None when the log has too few."""
    att = np.asarray(getattr(vlog, "attitude", np.zeros((0, 4))), float)
    if att.ndim != 2 or len(att) < MIN_SAMPLES:
        return None
    att = att[np.all(np.isfinite(att[:, :3]), axis=1)]
    if len(att) < MIN_SAMPLES:
        return None
    att = att[np.argsort(att[:, 0], kind="stable")]
    recv, boot, ned, rate = att[:, 0], att[:, 1], att[:, 2], att[:, 3]
    line = clock_line(recv, boot)
    delay = recv - boot - (line[1] + line[0] * recv)
    enu = np.pi / 2 - ned
    t = np.asarray(getattr(vlog, "t", ()), float)
    yaw = np.asarray(getattr(vlog, "yaw", ()), float)
    ok = np.isfinite(t) & np.isfinite(yaw)
    if ok.sum() >= 1:
        # each state sample holds the last record received
        k = np.clip(np.searchsorted(recv, t[ok], side="right") - 1, 0, len(recv) - 1)
        h = float(np.median(wrap(yaw[ok] - enu[k])))
    else:
        h = 0.0
    return VehicleHeading(recv - delay, enu + h, -rate, boot, delay, line, h)


@dataclass(frozen=True)
class ClockHeading:
    """Heading error against a reference on the vehicle's clock: median, max (°), the time of
    the max (mission s), the receive delays (s), how many samples."""

    median_deg: float
    max_deg: float
    time_of_max: float
    delay_median: float
    delay_max: float
    samples: int


def heading_error(vh: VehicleHeading, ref_t: np.ndarray, ref_yaw: np.ndarray,
                  t0: float = 0.0, t1: float = math.inf) -> ClockHeading | None:
    """|wrap(ψ_i − ψ*(w_i))| over the samples taken in [t0, t1] ∩ the reference's span."""
    ref_t = np.asarray(ref_t, float)
    ref_yaw = np.asarray(ref_yaw, float)
    if len(ref_t) < 2:
        return None
    m = (vh.when >= max(t0, ref_t[0])) & (vh.when <= min(t1, ref_t[-1]))
    if m.sum() < MIN_SAMPLES:
        return None
    err = np.degrees(np.abs(wrap(vh.psi[m] - np.interp(vh.when[m], ref_t, np.unwrap(ref_yaw)))))
    i = int(np.argmax(err))
    return ClockHeading(float(np.median(err)), float(err[i]), float(vh.when[m][i]),
                        float(np.median(vh.delay[m])), float(np.max(vh.delay[m])),
                        int(m.sum()))


def retime_headings(rows: list, references: dict, headings: dict[str, VehicleHeading],
                    t1: float) -> None:
    """Judge each tracking row's heading on its vehicle's clock where the log has its ATTITUDE
    (``heading_clock = "vehicle"``; the figures by arrival kept in ``heading_arrival_*``);
    ``references``: vehicle -> the reference the row was measured against (``t``, ``yaw``)."""
    for row in rows:
        vh, ref = headings.get(row.vehicle_id), references.get(row.vehicle_id)
        if vh is None or ref is None:
            continue
        e = heading_error(vh, ref.t, ref.yaw, 0.0, t1)
        if e is None:
            continue
        row.heading_arrival_median_deg = row.heading_median_deg
        row.heading_arrival_max_deg = row.heading_max_deg
        row.heading_arrival_time_of_max = row.heading_time_of_max
        row.heading_median_deg, row.heading_max_deg = e.median_deg, e.max_deg
        row.heading_time_of_max = e.time_of_max
        row.heading_delay_median, row.heading_delay_max = e.delay_median, e.delay_max
        row.heading_clock = "vehicle"


def state_times(vh: VehicleHeading, t: np.ndarray) -> np.ndarray:
    """When each state sample (received at ``t``) was measured: its receive time less the
    delay of the last ATTITUDE received with it (one link, one burst)."""
    recv = vh.when + vh.delay
    k = np.clip(np.searchsorted(recv, t, side="right") - 1, 0, len(recv) - 1)
    return np.asarray(t, float) - vh.delay[k]


def retime_tracking(rows: list, references: dict, logs: dict, headings: dict[str, VehicleHeading],
                    t1: float) -> None:
    """Position error ||p_i − p*(w_i)|| with each state sample at the time its vehicle measured
    it (:func:`state_times`): median, max, its time and RMS replace the row's figures
    (``tracking_clock = "vehicle"``; by arrival kept in ``arrival_median`` / ``arrival_maximum``).
    ``references``: vehicle -> the reference of the row (``t``, ``p``); ``logs``: the vehicles'
    :class:`executor.log.reader.VehicleLog`."""
    for row in rows:
        vh, ref, vlog = (headings.get(row.vehicle_id), references.get(row.vehicle_id),
                         logs.get(row.vehicle_id))
        if vh is None or ref is None or vlog is None or len(ref.t) < 2:
            continue
        t = np.asarray(vlog.t, float)
        p = np.asarray(vlog.position, float)
        ok = np.isfinite(t) & np.all(np.isfinite(p), axis=1)
        when = state_times(vh, t[ok])
        p = p[ok]
        m = (when >= max(0.0, ref.t[0])) & (when <= min(t1, ref.t[-1]))
        if m.sum() < MIN_SAMPLES:
            continue
        rp = np.column_stack([np.interp(when[m], ref.t, np.asarray(ref.p)[:, j])
                              for j in range(3)])
        err = np.linalg.norm(p[m] - rp, axis=1)
        i = int(np.argmax(err))
        row.arrival_median, row.arrival_maximum = row.median, row.maximum
        row.median, row.maximum = float(np.median(err)), float(err[i])
        row.time_of_max, row.rms = float(when[m][i]), float(np.sqrt(np.mean(err ** 2)))
        row.tracking_clock = "vehicle"


# s: an estimator reset this long before the mission clock starts may still explain a heading
# figure in it (the mission is judged from t = 0)
HEADING_RESET_LEAD_S = 3.0
