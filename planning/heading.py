"""Heading ψ of each drone along a plan (paper §5.1).

Desired heading per sample:

* during a target dwell [start, end]: the target's fixed ``heading`` (if it has one);
* during a blade sweep: facing the blade surface, ψ = atan2(−n_y, −n_x)
  (``BladeSide.heading_to_surface``);
* otherwise: along the direction of travel, ψ = atan2(v_y, v_x), held while the horizontal speed
  is below ``min_speed`` (hovering has no direction).

The desired sequence is unwrapped (no 2π jumps), then limited to a yaw rate |ψ̇| <= r by a
forward and a backward pass (ψ_k within ψ_{k∓1} ± r·Ts), after clipping every sample into the
band the prescribed headings leave (ψ_j ± r·Ts·|k − j| for every dwell / sweep sample j: the
drone turns *before* a dwell so it faces the target when the dwell starts), and finally smoothed
by a centred moving average of W samples, which keeps the rate bound and bounds the yaw
acceleration:
for u with |u_{k+1} − u_k| <= r·Ts the average y has

    |y_{k+1} − y_k| <= r·Ts,    |y_{k+1} − 2 y_k + y_{k−1}| <= 2 r·Ts / W,

so W >= 2 r / (a·Ts) gives |ψ̈| <= a. r and a are the vehicle's ``limits.yaw_rate`` and
``limits.yaw_acceleration`` (mission file; defaults 45°/s and 270°/s², within stock PX4 and
ArduCopter). The bounds hold for the differences of the samples, hence also for the central
differences the executor sends as the yaw-rate feed-forward (:func:`heading_rates`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planning.mission import Mission
from planning.trajectory import TaskVisit


def desired_heading(
    mission: Mission,
    t: np.ndarray,
    v: np.ndarray,
    visits: Sequence[TaskVisit],
    initial: float = 0.0,
    min_speed: float = 0.15,
) -> np.ndarray:
    """Unsmoothed ψ_k (rad, wrapped) from travel direction, dwell and sweep headings."""
    return _desired(mission, t, v, visits, initial, min_speed)[0]


def _desired(mission: Mission, t: np.ndarray, v: np.ndarray, visits: Sequence[TaskVisit],
             initial: float, min_speed: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """(ψ_k wrapped, mask of the samples whose heading a dwell or a sweep prescribes)."""
    targets = {tg.id: tg for tg in mission.targets}
    sides = {s.id: s for b in mission.blades for s in b.sides}
    speed = np.hypot(v[:, 0], v[:, 1])
    psi = np.empty(len(t))
    held = np.zeros(len(t), dtype=bool)
    last = initial
    for k in range(len(t)):
        if speed[k] >= min_speed:
            last = float(np.arctan2(v[k, 1], v[k, 0]))
        psi[k] = last
    for visit in visits:
        mask = (t >= visit.start - 1e-9) & (t <= visit.end + 1e-9)
        if visit.kind == "target":
            heading = targets[visit.task_id].heading if visit.task_id in targets else None
        else:
            heading = sides[visit.side_id].heading_to_surface if visit.side_id in sides else None
        if heading is not None:
            psi[mask] = heading
            held |= mask
    return psi, held


def smoothing_window(ts: float, max_rate: float, max_accel: float | None,
                     window: int = 5) -> int:
    """W: at least ``window`` and 2 r / (a·Ts) samples (see the module docstring), odd."""
    w = max(1, int(window))
    if max_accel is not None:
        w = max(w, math.ceil(2.0 * max_rate / (max_accel * ts) - 1e-9))
    return w if w % 2 else w + 1


def _reachable(out: np.ndarray, held: np.ndarray, step: float) -> np.ndarray:
    """ψ clipped into the band every held sample allows: lo_k = max_j (ψ_j − step·|k − j|),
    hi_k = min_j (ψ_j + step·|k − j|) over held j (both step-Lipschitz, so the forward and
    backward passes stay inside). Unchanged if two holds contradict each other (lo > hi)."""
    idx = np.flatnonzero(held)
    if len(idx) == 0:
        return out
    dist = step * np.abs(np.arange(len(out))[:, None] - idx[None, :])
    lo = (out[idx][None, :] - dist).max(axis=1)
    hi = (out[idx][None, :] + dist).min(axis=1)
    if np.any(lo > hi + 1e-12):
        return out
    return np.clip(out, lo, hi)


def rate_limited(psi: np.ndarray, ts: float, max_rate: float, window: int = 5,
                 max_accel: float | None = None, held: np.ndarray | None = None) -> np.ndarray:
    """Unwrap, limit |ψ̇| <= max_rate (forward and backward pass), smooth over
    :func:`smoothing_window` samples (|ψ̈| <= max_accel); unwrapped output. ``held`` marks the
    samples whose heading is prescribed (dwells, sweeps): the drone turns early enough to meet
    them (the band of :func:`_reachable`)."""
    out = np.unwrap(psi)
    window = smoothing_window(ts, max_rate, max_accel, window)
    step = max_rate * ts
    if held is not None:
        out = _reachable(out, np.asarray(held, dtype=bool), step)
    for k in range(1, len(out)):  # forward
        out[k] = np.clip(out[k], out[k - 1] - step, out[k - 1] + step)
    for k in range(len(out) - 2, -1, -1):  # backward
        out[k] = np.clip(out[k], out[k + 1] - step, out[k + 1] + step)
    if window > 1 and len(out) > 1:  # padded: the bounds hold for any length
        pad = window // 2
        padded = np.concatenate([np.full(pad, out[0]), out, np.full(pad, out[-1])])
        out = np.convolve(padded, np.ones(window) / window, mode="valid")
    return out


def yaw_limits(mission: Mission, vehicle_id: str | None = None) -> tuple[float, float | None]:
    """(r, a): the yaw-rate and yaw-acceleration bounds of ``vehicle_id``, or without one the
    tightest of the fleet's (a heading every drone may fly)."""
    vehicles = [mission.vehicle(vehicle_id)] if vehicle_id else list(mission.vehicles)
    rate = min(v.limits.yaw_rate for v in vehicles)
    accels = [v.limits.yaw_acceleration for v in vehicles
              if v.limits.yaw_acceleration is not None]
    return rate, (min(accels) if accels else None)


def plan_heading(
    mission: Mission,
    t: np.ndarray,
    v: np.ndarray,
    visits: Sequence[TaskVisit],
    initial: float = 0.0,
    max_rate: float | None = None,
    vehicle_id: str | None = None,
    max_accel: float | None = None,
) -> np.ndarray:
    """ψ_k for one drone: desired heading, unwrapped, rate-limited and smoothed (radians).
    The bounds default to :func:`yaw_limits` (the vehicle's, or the fleet's tightest)."""
    rate, accel = yaw_limits(mission, vehicle_id)
    rate = rate if max_rate is None else min(rate, max_rate)
    accel = accel if max_accel is None else (max_accel if accel is None else min(accel,
                                                                              max_accel))
    psi, held = _desired(mission, t, v, visits, initial)
    return rate_limited(psi, mission.ts, rate, max_accel=accel, held=held)


def heading_rates(t: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """ψ̇ of stored samples: central differences of the unwrapped heading (one-sided at the
    ends) — the derivative of the stored yaw, as the executor computes its feed-forward."""
    if len(t) < 2:
        return np.zeros(len(t))
    return np.gradient(np.unwrap(np.asarray(yaw, float)), np.asarray(t, float))
