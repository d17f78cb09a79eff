"""Heading ψ of each drone along a plan (paper §5.1).

Desired heading per sample:

* during a target dwell [start, end]: the target's fixed ``heading`` (if it has one);
* during a blade sweep: facing the blade surface, ψ = atan2(−n_y, −n_x)
  (``BladeSide.heading_to_surface``);
* otherwise: along the direction of travel, ψ = atan2(v_y, v_x), held while the horizontal speed
  is below ``min_speed`` (hovering has no direction).

The desired sequence is unwrapped (no 2π jumps), then limited to a yaw rate |ψ̇| <= ``max_rate``
by a forward and a backward pass (ψ_k within ψ_{k∓1} ± max_rate·Ts; the backward pass lets the
drone turn *before* a dwell so it faces the target when the dwell starts), and finally smoothed
by a short centred moving average (which keeps the rate bound).
"""

from __future__ import annotations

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
    targets = {tg.id: tg for tg in mission.targets}
    sides = {s.id: s for b in mission.blades for s in b.sides}
    speed = np.hypot(v[:, 0], v[:, 1])
    psi = np.empty(len(t))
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
    return psi


def rate_limited(psi: np.ndarray, ts: float, max_rate: float, window: int = 5) -> np.ndarray:
    """Unwrap, limit |ψ̇| <= max_rate (forward and backward pass), smooth; unwrapped output."""
    out = np.unwrap(psi)
    step = max_rate * ts
    for k in range(1, len(out)):  # forward
        out[k] = np.clip(out[k], out[k - 1] - step, out[k - 1] + step)
    for k in range(len(out) - 2, -1, -1):  # backward
        out[k] = np.clip(out[k], out[k + 1] - step, out[k + 1] + step)
    if window > 1 and len(out) > window:
        pad = window // 2
        padded = np.concatenate([np.full(pad, out[0]), out, np.full(pad, out[-1])])
        out = np.convolve(padded, np.ones(window) / window, mode="valid")
    return out


def plan_heading(
    mission: Mission,
    t: np.ndarray,
    v: np.ndarray,
    visits: Sequence[TaskVisit],
    initial: float = 0.0,
    max_rate: float = np.pi / 2,
) -> np.ndarray:
    """ψ_k for one drone: desired heading, unwrapped, rate-limited and smoothed (radians)."""
    return rate_limited(desired_heading(mission, t, v, visits, initial), mission.ts, max_rate)
