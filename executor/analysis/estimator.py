"""What the vehicle's own estimator did during the mission, and the flight's figures it explains.

**Estimator resets.** PX4 counts every reset of its EKF2 states in ODOMETRY ``reset_counter``
(EKF2 ``PublishOdometry``: the sum of the quaternion, NE/D velocity and NE/D position reset
counts); one that follows takeoff is the in-flight heading realignment to the magnetometer
(``Ekf::checkHaglYawResetReq``: once in the air and first above 1.5 m above the ground) or a
position reset. A reset is timed on the vehicle's clock (ODOMETRY ``time_usec`` through the
ATTITUDE clock line, :mod:`executor.analysis.vehicle_clock`); its heading jump is what the
ATTITUDE heading moved beyond what its yaw rate explains across the reset:

    Δψ = Σ_i wrap(ψ_{i+1} − ψ_i − ½(ψ̇_i + ψ̇_{i+1})(b_{i+1} − b_i))   over the samples spanning it

**Ground contact and the height estimate.** PX4 SIH's downward rangefinder (DISTANCE_SENSOR)
reads the true height above its flat ground, −z_true / cos(tilt) (``Sih::send_dist_snsr``),
and SIH's ground stops a vehicle that reaches it in one step. Its height estimate error is
e_z = z_est − range; a reading ≤ :data:`GROUND_M` while the estimate says the vehicle is more
than :data:`AIRBORNE_M` up is a ground contact the autopilot did not see.

**Velocity against GNSS.** A vehicle's controller flies its estimator's velocity; the GNSS
receiver measures velocity independently (GPS_RAW_INT ``vel`` along ``cog``; PX4 SIH's within
0.08 m/s of the truth, median). The check is e_v = |v̂_NE − v_GNSS,NE| at each GNSS sample
(PX4 stamps it on its boot clock, mapped through the ATTITUDE clock line; otherwise its arrival),
the estimate interpolated there. On PX4 SIH the EKF2 velocity was 0.15–0.35 m/s off (median,
max 0.95) while its own innovation test passed: the vehicle then flies that much off its
setpoints however well it tracks its estimate.

**Causes.** A heading maximum within :data:`HEADING_AFTER_RESET_S` after a heading reset of at
least :data:`MIN_JUMP_DEG` is named as following it; a failing specification of a vehicle (or a
pair) that touched the ground during the mission, and its replans after the contact, are named
as following the contact; a failing specification of a vehicle whose median e_v over the
:data:`VELOCITY_WINDOW_S` before the specification's worst time is at least
:data:`VELOCITY_OFF_MS` is named as following its velocity estimate.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from executor.analysis.vehicle_clock import (
    VehicleHeading,
    boot_to_mission,
    receive_delays,
    wrap,
)

GROUND_M = 0.05  # m: a rangefinder reading this low is the ground
AIRBORNE_M = 0.3  # m: an estimate this far above the ground says "flying"
MIN_CONTACT_S = 0.1  # s: a shorter run of ground readings is noise
MIN_JUMP_DEG = 2.0  # °: a smaller heading jump explains no heading figure
HEADING_AFTER_RESET_S = 3.0  # s: the heading controller (τ ≈ 0.4 s) has long recovered after
VELOCITY_OFF_MS = 0.2  # m/s: a median e_v this large is the estimator's, not the receiver's
VELOCITY_WINDOW_S = 3.0  # s before a spec's worst time: the position loop (P ≈ 1/s) forgets older
MIN_GNSS_SAMPLES = 5  # fewer GNSS samples in the mission say nothing
BOOT_CLOCK_MAX_S = 1e8  # s: a larger GPS_RAW_INT time_usec is UNIX time (ArduPilot), not boot


@dataclass
class EstimatorReset:
    """An estimator reset of one vehicle (mission s on its clock), its heading jump (°, None
    without ATTITUDE across it) and the counter it was read from."""

    vehicle_id: str
    t: float
    heading_jump_deg: float | None
    counter: int  # the counter's new value (−1: announced in a STATUSTEXT)
    source: str = "ODOMETRY reset_counter"


@dataclass
class GroundContact:
    """A run of rangefinder ground readings while the estimate said airborne: start and end
    (mission s), the estimate's height at the start (m) and the least range read (m)."""

    vehicle_id: str
    start: float
    end: float
    estimate_height: float
    range_min: float


@dataclass
class HeightCheck:
    """One vehicle's height estimate against its rangefinder over the mission: e_z = z_est −
    range (m), least, greatest and median, and how many readings. A median far from 0 with
    a narrow spread is an offset of the estimate's vertical origin (PX4: an origin altitude
    or a barometer calibration taken from a GNSS height); a wide spread is the estimate
    wandering in flight."""

    vehicle_id: str
    error_min: float
    error_max: float
    samples: int
    error_median: float = math.nan


@dataclass
class VelocityCheck:
    """One vehicle's velocity estimate against its GNSS velocity over the mission: e_v (m/s)
    median and greatest, how many GNSS samples, and the samples (mission s, m/s)."""

    vehicle_id: str
    error_median: float
    error_max: float
    samples: int
    when: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    error: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def median_over(self, t0: float, t1: float) -> float:
        """The median e_v of the samples in [t0, t1] (nan without any)."""
        m = (self.when >= t0) & (self.when <= t1)
        return float(np.median(self.error[m])) if m.any() else math.nan

    def to_json(self) -> dict[str, Any]:
        return {"vehicle_id": self.vehicle_id, "error_median": self.error_median,
                "error_max": self.error_max, "samples": self.samples}


@dataclass
class Cause:
    """A figure of the flight and what the log says caused it."""

    vehicle_id: str
    t: float
    what: str  # the figure explained: "heading max", "hm.uav2", "replan", ...
    cause: str  # "estimator heading reset" | "ground contact"
    text: str  # the cause, as it happened
    cause_t: float = math.nan  # mission s of the reset or the contact's start


@dataclass
class EstimatorReport:
    resets: list[EstimatorReset] = field(default_factory=list)
    contacts: list[GroundContact] = field(default_factory=list)
    heights: list[HeightCheck] = field(default_factory=list)
    velocities: list[VelocityCheck] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        from dataclasses import asdict

        return {"resets": [asdict(r) for r in self.resets],
                "ground_contacts": [asdict(c) for c in self.contacts],
                "height_estimate": [asdict(h) for h in self.heights],
                "velocity_estimate": [v.to_json() for v in self.velocities]}


def heading_jump(vh: VehicleHeading, b0: float, b1: float) -> float | None:
    """Δψ (°) across boot times [b0, b1] (module docstring), None without samples around it."""
    i0 = int(np.searchsorted(vh.boot, b0, side="right")) - 1
    i1 = int(np.searchsorted(vh.boot, b1, side="left"))
    if i0 < 0 or i1 >= len(vh.boot) or i1 <= i0:
        return None
    psi, rate, b = vh.psi[i0:i1 + 1], vh.yawspeed[i0:i1 + 1], vh.boot[i0:i1 + 1]
    resid = wrap(np.diff(psi) - 0.5 * (rate[1:] + rate[:-1]) * np.diff(b))
    return float(np.degrees(np.sum(resid)))


def resets_of(vid: str, vlog: Any, vh: VehicleHeading | None, t0: float,
              t1: float) -> list[EstimatorReset]:
    """The increments of ODOMETRY ``reset_counter`` in mission time [t0, t1]."""
    odo = np.asarray(getattr(vlog, "odometry", np.zeros((0, 3))), float)
    if odo.ndim != 2 or len(odo) < 2:
        return []
    odo = odo[np.argsort(odo[:, 0], kind="stable")]
    line = vh.line if vh is not None else None
    when = (boot_to_mission(odo[:, 1], line) if line is not None
            else odo[:, 0] - receive_delays(odo[:, 0], odo[:, 1]))
    out = []
    for i in np.flatnonzero(np.diff(odo[:, 2]) != 0) + 1:
        if not t0 <= when[i] <= t1:
            continue
        jump = heading_jump(vh, odo[i - 1, 1], odo[i, 1]) if vh is not None else None
        out.append(EstimatorReset(vid, float(when[i]), jump, int(odo[i, 2])))
    return out


# what ArduPilot's EKF3 says when it resets its heading in flight ("EKF3 IMU0 MAG0 in-flight
# yaw alignment complete", "EKF3 IMU0 yaw aligned", "... emergency yaw reset")
_YAW_TEXT = re.compile(r"\byaw\b.*\b(align|reset)", re.IGNORECASE)


def text_resets(vid: str, log: Any, vh: VehicleHeading | None, t0: float,
                t1: float) -> list[EstimatorReset]:
    """Heading resets an autopilot announced in a STATUSTEXT (ArduPilot's EKF3, which sends
    no ODOMETRY), timed by arrival; the jump over the 0.5 s of ATTITUDE before the text."""
    out = []
    for e in getattr(log, "events", ()):
        if (e.kind != "statustext" or e.vehicle != vid or not _YAW_TEXT.search(e.text)
                or not t0 <= e.t <= t1):
            continue
        jump = None
        if vh is not None:
            slope, icpt = vh.line
            b1 = e.t - (icpt + slope * e.t)  # the boot time of a sample received then
            jump = heading_jump(vh, b1 - 0.5, b1)
        text = e.text.split(": ", 1)[1] if e.text.startswith(f"{vid}: ") else e.text
        out.append(EstimatorReset(vid, float(e.t), jump, -1, f"STATUSTEXT '{text.strip()}'"))
    return out


def heights_of(vid: str, vlog: Any, vh: VehicleHeading | None, t0: float,
               t1: float) -> tuple[HeightCheck | None, list[GroundContact]]:
    """e_z over [t0, t1] and the ground contacts in it (module docstring)."""
    rng = np.asarray(getattr(vlog, "rangefinder", np.zeros((0, 3))), float)
    t = np.asarray(getattr(vlog, "t", ()), float)
    if rng.ndim != 2 or len(rng) < 2 or len(t) < 2:
        return None, []
    rng = rng[np.argsort(rng[:, 0], kind="stable")]
    when = boot_to_mission(rng[:, 1], vh.line) if vh is not None else rng[:, 0]
    m = (when >= t0) & (when <= t1)
    if not m.any():
        return None, []
    when, dist = when[m], rng[m, 2]
    z = np.interp(when, t, np.asarray(vlog.position, float)[:, 2])
    err = z - dist
    check = HeightCheck(vid, float(err.min()), float(err.max()), int(m.sum()),
                        float(np.median(err)))
    ground = (dist <= GROUND_M) & (z > AIRBORNE_M)
    contacts = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ground.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if when[b - 1] - when[a] >= MIN_CONTACT_S:
            contacts.append(GroundContact(vid, float(when[a]), float(when[b - 1]),
                                          float(z[a]), float(dist[a:b].min())))
    return check, contacts


def velocity_of(vid: str, vlog: Any, vh: VehicleHeading | None, t0: float,
                t1: float) -> VelocityCheck | None:
    """e_v over mission time [t0, t1] (module docstring); None with too few GNSS samples."""
    gnss = np.asarray(getattr(vlog, "gnss", np.zeros((0, 4))), float)
    t = np.asarray(getattr(vlog, "t", ()), float)
    vel = np.asarray(getattr(vlog, "velocity", np.zeros((0, 3))), float)
    if gnss.ndim != 2 or len(gnss) < MIN_GNSS_SAMPLES or len(t) < 2 or vel.shape[0] != len(t):
        return None
    gnss = gnss[np.argsort(gnss[:, 0], kind="stable")]
    boot = gnss[:, 1]
    if vh is not None and np.all((boot > 0) & (boot < BOOT_CLOCK_MAX_S)):
        when = boot_to_mission(boot, vh.line)
    else:
        when = gnss[:, 0]
    m = (when >= max(t0, t[0])) & (when <= min(t1, t[-1]))
    if m.sum() < MIN_GNSS_SAMPLES:
        return None
    east = np.interp(when[m], t, vel[:, 0])
    north = np.interp(when[m], t, vel[:, 1])
    err = np.hypot(north - gnss[m, 2], east - gnss[m, 3])
    return VelocityCheck(vid, float(np.median(err)), float(err.max()), int(m.sum()),
                         when[m], err)


def estimator_report(log: Any, headings: dict[str, VehicleHeading], t0: float,
                     t1: float) -> EstimatorReport:
    """Resets, height checks, ground contacts and velocity checks (from mission time 0) of
    every vehicle in mission time [t0, t1]."""
    report = EstimatorReport()
    for vid, vlog in sorted(getattr(log, "vehicles", {}).items()):
        vh = headings.get(vid)
        report.resets += resets_of(vid, vlog, vh, t0, t1) or text_resets(vid, log, vh, t0, t1)
        check, contacts = heights_of(vid, vlog, vh, t0, t1)
        if check is not None:
            report.heights.append(check)
        report.contacts += contacts
        velocity = velocity_of(vid, vlog, vh, max(t0, 0.0), t1)
        if velocity is not None:
            report.velocities.append(velocity)
    return report


def _involves(spec_name: str, spec_vehicle: str | None, vid: str) -> bool:
    return spec_vehicle == vid or vid in spec_name.split(".")


def causes(analysis: Any, report: EstimatorReport) -> list[Cause]:
    """The figures of ``analysis`` the estimator report explains (module docstring)."""
    out: list[Cause] = []
    for tr in analysis.safety.tracking:
        t_max = tr.heading_time_of_max
        if t_max is None or tr.heading_max_deg is None:
            continue
        before = [r for r in report.resets if r.vehicle_id == tr.vehicle_id
                  and r.heading_jump_deg is not None and abs(r.heading_jump_deg) >= MIN_JUMP_DEG
                  and r.t - 0.1 <= t_max <= r.t + HEADING_AFTER_RESET_S]
        if before:
            r = before[-1]
            out.append(Cause(tr.vehicle_id, t_max,
                             f"heading max {tr.heading_max_deg:.1f}° at {t_max:.2f} s",
                             "estimator heading reset",
                             f"estimator heading reset at t = {r.t:.2f} s (jump "
                             f"{r.heading_jump_deg:+.1f}°, {r.source})", r.t))
    failing = [s for s in analysis.specs if not s.satisfied]
    for c in report.contacts:
        what = (f"on the ground t = {c.start:.2f}–{c.end:.2f} s by its rangefinder (reading "
                f"{c.range_min:.2f} m) while its height estimate read "
                f"{c.estimate_height:.2f} m")
        found = []
        for tr in analysis.safety.tracking:
            t_max = tr.heading_time_of_max
            if (tr.vehicle_id == c.vehicle_id and t_max is not None
                    and c.start <= t_max <= c.end + HEADING_AFTER_RESET_S):
                found.append((t_max, f"heading max {tr.heading_max_deg:.1f}° at {t_max:.2f} s"))
        found += [(c.start, s.name) for s in failing
                  if _involves(s.name, s.vehicle, c.vehicle_id)]
        found += [(rp.t, f"replan at {rp.t:.2f} s") for rp in analysis.replans
                  if rp.vehicle == c.vehicle_id and rp.t >= c.start]
        for t, name in found or [(c.start, "ground contact")]:
            out.append(Cause(c.vehicle_id, t, name, "ground contact", what, c.start))
    for v in report.velocities:
        for s in failing:
            if not _involves(s.name, s.vehicle, v.vehicle_id) or not math.isfinite(
                    s.worst_time):
                continue
            t0 = s.worst_time - VELOCITY_WINDOW_S
            off = v.median_over(t0, s.worst_time)
            if not off >= VELOCITY_OFF_MS:
                continue
            what = (f"velocity estimate off its GNSS velocity by {off:.2f} m/s (median) in the "
                    f"{VELOCITY_WINDOW_S:.0f} s before t = {s.worst_time:.2f} s (the mission: "
                    f"{v.error_median:.2f} m/s median, {v.error_max:.2f} max)")
            out.append(Cause(v.vehicle_id, s.worst_time, s.name, "estimator velocity", what,
                             t0))
    return out


def grouped(found: list[Cause]) -> list[tuple[Cause, list[str]]]:
    """One entry per cause (vehicle, kind, time) with the figures it explains, in order."""
    groups: dict[tuple[str, str, float | None], tuple[Cause, list[str]]] = {}
    for c in found:
        key = (c.vehicle_id, c.cause, round(c.cause_t, 3) if math.isfinite(c.cause_t) else None)
        groups.setdefault(key, (c, []))[1].append(c.what)
    return sorted(groups.values(), key=lambda g: (
        g[0].cause_t if math.isfinite(g[0].cause_t) else -math.inf, g[0].vehicle_id))


def describe_reset(r: EstimatorReset) -> str:
    jump = "" if r.heading_jump_deg is None or not math.isfinite(r.heading_jump_deg) else \
        f", heading jump {r.heading_jump_deg:+.1f}°"
    counter = f" → {r.counter}" if r.counter >= 0 else ""
    return f"estimator reset ({r.source}{counter}){jump}"
