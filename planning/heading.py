"""Heading ψ of each drone along a plan (paper §5.1).

Desired heading per sample:

* during a target dwell [start, end]: the target's fixed ``heading`` (if it has one);
* during a blade sweep: facing the blade surface, ψ = atan2(−n_y, −n_x)
  (``BladeSide.heading_to_surface``);
* otherwise: along the direction of travel, ψ = atan2(v_y, v_x), held while the horizontal speed
  is below ``min_speed`` (hovering has no direction).

The desired sequence is unwrapped (no 2π jumps), then limited to a yaw rate |ψ̇| <= r by a
forward and a backward pass (ψ_k within ψ_{k∓1} ± r·Ts, lowered to a·t·Ts/2 within t of either
end: the heading starts and ends at rest), after widening every dwell / sweep by half a
smoothing window and clipping every sample into the band those prescribed headings leave
(ψ_j ± r·Ts·|k − j| for every such sample j: the drone turns *before* a dwell so it faces the
target from the dwell's first sample, the smoothing included), and finally smoothed
by a centred moving average of W samples, which keeps the rate bound and bounds the yaw
acceleration:
for u with |u_{k+1} − u_k| <= r·Ts the average y has

    |y_{k+1} − y_k| <= r·Ts,    |y_{k+1} − 2 y_k + y_{k−1}| <= 2 r·Ts / W,

so W >= 2 r / (a·Ts) gives |ψ̈| <= a. r and a are the vehicle's ``limits.yaw_rate`` and
``limits.yaw_acceleration`` (mission file; defaults 60°/s and 60°/s², what stock PX4 SIH and
ArduCopter follow). The bounds hold for the differences of the samples, hence also for the central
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


def _band(out: np.ndarray, held: np.ndarray,
          reach: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(lo, hi): the band every held sample allows, lo_k = max_j (ψ_j − |R_k − R_j|),
    hi_k = min_j (ψ_j + |R_k − R_j|) over held j, R the cumulative largest turn (both bounds
    are within the per-step bound, so the forward and backward passes stay inside); None if
    two holds contradict each other (lo > hi: no turn is fast enough between them)."""
    idx = np.flatnonzero(held)
    if len(idx) == 0:
        return np.full(len(out), -np.inf), np.full(len(out), np.inf)
    dist = np.abs(reach[:, None] - reach[idx][None, :])
    lo = (out[idx][None, :] - dist).max(axis=1)
    hi = (out[idx][None, :] + dist).min(axis=1)
    return None if np.any(lo > hi + 1e-12) else (lo, hi)


def _runs(held: np.ndarray) -> list[np.ndarray]:
    """The held samples as contiguous runs (one per dwell or sweep), in time order."""
    idx = np.flatnonzero(held)
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if len(idx) else []


def _reachable(out: np.ndarray, held: np.ndarray, reach: np.ndarray, pad: int) -> np.ndarray:
    """ψ clipped into the band of the holds (:func:`_band`), each widened by ``pad`` samples
    (:func:`_widened`); where the widened holds contradict, with less widening (pad/2, …, 0);
    where even the bare holds contradict, the holds that fit after the earlier ones (in time
    order; a hold no turn can reach in time is met as closely as the bounds allow)."""
    while True:
        wide_out, wide = _widened(out, held, pad)
        band = _band(wide_out, wide, reach)
        if band is not None:
            return np.clip(wide_out, *band)
        if pad == 0:
            break
        pad //= 2
    keep = np.zeros_like(held)
    for run in _runs(held):
        trial = keep.copy()
        trial[run] = True
        if _band(out, trial, reach) is not None:
            keep = trial
    band = _band(out, keep, reach)
    return out if band is None else np.clip(out, *band)


def _steps(n: int, ts: float, max_rate: float, max_accel: float | None,
           pad: int = 0) -> np.ndarray:
    """Largest |ψ_k − ψ_{k−1}| (k = 1…n−1): r·Ts, lowered near both ends to a·t·Ts/2, t the
    time to the nearer end less ``pad`` samples (none within them), so that the smoothed
    heading starts and ends at rest (the vehicle holds its heading before the plan starts and
    after it ends)."""
    step = np.full(max(n - 1, 0), max_rate * ts)
    if max_accel is None or n < 2:
        return step
    k = np.arange(1, n)
    t_end = np.maximum(np.minimum(k, n - k) - pad, 0) * ts
    return np.minimum(step, 0.5 * max_accel * t_end * ts)


def _widened(out: np.ndarray, held: np.ndarray, pad: int) -> tuple[np.ndarray, np.ndarray]:
    """Every hold extended by ``pad`` samples on both sides into samples no hold prescribes
    (nearest hold first): a centred average over 2·pad + 1 samples of a held sample then
    averages the held heading alone, so the smoothing does not blur a dwell's first or last
    samples (the drone is turned ``pad`` samples before the dwell starts)."""
    out, held = out.copy(), held.copy()
    for _ in range(pad):
        grow = held.copy()
        nxt = np.zeros_like(held)
        nxt[:-1] = held[1:] & ~held[:-1]  # k free, k + 1 held
        prv = np.zeros_like(held)
        prv[1:] = held[:-1] & ~held[1:]  # k free, k − 1 held
        out[nxt] = out[np.flatnonzero(nxt) + 1]
        both = prv & ~nxt
        out[both] = out[np.flatnonzero(both) - 1]
        grow |= nxt | prv
        held = grow
    return out, held


def rate_limited(psi: np.ndarray, ts: float, max_rate: float, window: int = 5,
                 max_accel: float | None = None, held: np.ndarray | None = None) -> np.ndarray:
    """Unwrap, limit |ψ̇| <= max_rate (forward and backward pass), smooth over
    :func:`smoothing_window` samples (|ψ̈| <= max_accel); unwrapped output. ``held`` marks the
    samples whose heading is prescribed (dwells, sweeps): each hold is widened by half a window
    and the drone turns early enough to meet it (:func:`_reachable`), so the smoothed heading
    still equals the prescribed one on every held sample whose neighbouring holds leave room."""
    out = np.unwrap(psi)
    window = smoothing_window(ts, max_rate, max_accel, window)
    step = _steps(len(out), ts, max_rate, max_accel, window // 2)
    if held is not None:
        out = _reachable(out, np.asarray(held, dtype=bool),
                         np.concatenate([[0.0], np.cumsum(step)]), window // 2)
    for k in range(1, len(out)):  # forward
        out[k] = np.clip(out[k], out[k - 1] - step[k - 1], out[k - 1] + step[k - 1])
    for k in range(len(out) - 2, -1, -1):  # backward
        out[k] = np.clip(out[k], out[k + 1] - step[k], out[k + 1] + step[k])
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
    initial: float | None = None,
    max_rate: float | None = None,
    vehicle_id: str | None = None,
    max_accel: float | None = None,
) -> np.ndarray:
    """ψ_k for one drone: desired heading, unwrapped, rate-limited and smoothed (radians).
    The bounds default to :func:`yaw_limits` (the vehicle's, or the fleet's tightest).
    ``initial`` is the heading held before the drone moves; None: the first prescribed
    heading (the drone is turned to ψ_0 before the plan starts, so it need not turn at t = 0),
    else 0."""
    rate, accel = yaw_limits(mission, vehicle_id)
    rate = rate if max_rate is None else min(rate, max_rate)
    accel = accel if max_accel is None else (max_accel if accel is None else min(accel,
                                                                              max_accel))
    if initial is None:
        psi, held = _desired(mission, t, v, visits, 0.0)
        initial = float(psi[np.argmax(held)]) if held.any() else 0.0
    psi, held = _desired(mission, t, v, visits, initial)
    return rate_limited(psi, mission.ts, rate, max_accel=accel, held=held)


def heading_rates(t: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """ψ̇ of stored samples: central differences of the unwrapped heading (one-sided at the
    ends) — the derivative of the stored yaw, as the executor computes its feed-forward."""
    if len(t) < 2:
        return np.zeros(len(t))
    return np.gradient(np.unwrap(np.asarray(yaw, float)), np.asarray(t, float))
