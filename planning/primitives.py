"""Time-optimal motion primitives of a multirotor, per axis and synchronised over three axes.

Each ENU axis j of drone d is a double integrator p̈ = a with asymmetric bounds
(paper §3.1, eq. 5 constraints)

    ᵈv̲⁽ʲ⁾ <= v <= ᵈv̄⁽ʲ⁾,      ᵈa̲⁽ʲ⁾ <= a <= ᵈā⁽ʲ⁾,      v̲, a̲ < 0 < v̄, ā.

The time-optimal transfer (p₀, v₀) → (p₁, v₁) on one axis is bang–coast–bang: accelerate at a
bound to a cruise velocity v_c, cruise, change to v₁ at a bound. Its duration for a given v_c is

    T(v_c) = |v_c − v₀| / a₁ + |v₁ − v_c| / a₃ + (D − d₁ − d₃) / v_c,
    d₁ = (v_c² − v₀²) / (2 s₁ a₁),  d₃ = (v₁² − v_c²) / (2 s₃ a₃),

with D = p₁ − p₀, s the sign of each velocity change and a₁, a₃ the magnitude of the bound in
that direction. The minimum over v_c is reached at v_c = v̄ or v̲ (trapezoid) when the cruise
distance D − d₁ − d₃ has the sign of v_c, otherwise at the peak v_p with D = d₁ + d₃ and no
cruise (triangle). Rest-to-rest on a positive distance this gives the closed forms

    trapezoid (D >= v̄²/2 (1/ā + 1/|a̲|)):  T = D/v̄ + v̄/2 (1/ā + 1/|a̲|),
    triangle:                               v_p = sqrt(2D / (1/ā + 1/|a̲|)),  T = v_p (1/ā + 1/|a̲|).

Three axes are synchronised (so the drone flies a straight line rest-to-rest, as the paper's
primitives of Silano et al. RAL 2021 do) by giving every axis the duration of the slowest one,
T = max_j T_j*, and lowering the other axes' cruise velocity until their transfer takes exactly T
(bisection on v_c; for rest-to-rest T(v_c) is strictly decreasing on (0, v_p]). These synchronised
durations are the MILP edge weights w_ij|d of eq. 4a (see :mod:`planning.assignment`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planning.mission import Limits

_EPS = 1e-12


@dataclass(frozen=True)
class AxisProfile:
    """Piecewise-constant acceleration on one axis from (p0, v0): segments (duration, accel)."""

    p0: float
    v0: float
    durations: tuple[float, ...]
    accels: tuple[float, ...]

    @property
    def duration(self) -> float:
        return float(sum(self.durations))

    @property
    def end(self) -> tuple[float, float]:
        """(p, v) at the end of the profile."""
        p, v = self.p0, self.v0
        for dt, acc in zip(self.durations, self.accels, strict=True):
            p += v * dt + 0.5 * acc * dt * dt
            v += acc * dt
        return p, v

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a) at times ``t`` (s from the start); held at rest/cruise after the end."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p = np.full_like(t, self.p0)
        v = np.full_like(t, self.v0)
        a = np.zeros_like(t)
        start, p_seg, v_seg = 0.0, self.p0, self.v0
        assigned = np.zeros(t.shape, dtype=bool)
        for dt, acc in zip(self.durations, self.accels, strict=True):
            if dt <= 0:
                continue
            mask = (~assigned) & (t < start + dt)
            tau = t[mask] - start
            tau = np.maximum(tau, 0.0)
            p[mask] = p_seg + v_seg * tau + 0.5 * acc * tau * tau
            v[mask] = v_seg + acc * tau
            a[mask] = acc
            assigned |= mask
            p_seg += v_seg * dt + 0.5 * acc * dt * dt
            v_seg += acc * dt
            start += dt
        rest = ~assigned
        tau = t[rest] - start
        p[rest] = p_seg + v_seg * np.maximum(tau, 0.0)
        v[rest] = v_seg
        return p, v, a


def _accel_mag(dv: float, a_min: float, a_max: float) -> float:
    """Magnitude of the acceleration bound used to change velocity by ``dv``."""
    return a_max if dv >= 0 else -a_min


def _profile_for_cruise(
    p0: float, v0: float, p1: float, v1: float, vc: float, a_min: float, a_max: float
) -> AxisProfile | None:
    """Bang–coast–bang through cruise ``vc``; None if the cruise distance has the wrong sign."""
    a1 = _accel_mag(vc - v0, a_min, a_max)
    a3 = _accel_mag(v1 - vc, a_min, a_max)
    t1 = abs(vc - v0) / a1
    t3 = abs(v1 - vc) / a3
    d1 = 0.5 * (v0 + vc) * t1
    d3 = 0.5 * (vc + v1) * t3
    rest = (p1 - p0) - d1 - d3
    if abs(vc) < _EPS:
        if abs(rest) > 1e-9:
            return None
        tc = 0.0
    else:
        tc = rest / vc
        if tc < -1e-12:
            return None
        tc = max(tc, 0.0)
    return AxisProfile(
        p0=p0,
        v0=v0,
        durations=(t1, tc, t3),
        accels=(math.copysign(a1, vc - v0) if t1 > 0 else 0.0, 0.0,
                math.copysign(a3, v1 - vc) if t3 > 0 else 0.0),
    )


def _peak_candidates(
    p0: float, v0: float, p1: float, v1: float, a_min: float, a_max: float
) -> list[float]:
    """Peak velocities v_p of the no-cruise (triangle) profiles: D = d₁(v_p) + d₃(v_p)."""
    dist = p1 - p0
    out: list[float] = []
    for up1 in (True, False):  # v_p >= v0 ?
        for up3 in (True, False):  # v1 >= v_p ?
            a1 = a_max if up1 else -a_min
            a3 = a_max if up3 else -a_min
            s1 = 1.0 if up1 else -1.0
            s3 = 1.0 if up3 else -1.0
            # D = (vp² − v0²)/(2 s1 a1) + (v1² − vp²)/(2 s3 a3)  →  α vp² = D + β
            alpha = 1.0 / (2 * s1 * a1) - 1.0 / (2 * s3 * a3)
            beta = v0 * v0 / (2 * s1 * a1) - v1 * v1 / (2 * s3 * a3)
            if abs(alpha) < _EPS:
                continue
            vp2 = (dist + beta) / alpha
            if vp2 < 0:
                continue
            for vp in (math.sqrt(vp2), -math.sqrt(vp2)):
                if (vp >= v0 - 1e-12) == up1 and (v1 >= vp - 1e-12) == up3:
                    out.append(vp)
    return out


def min_time_axis(
    p0: float,
    p1: float,
    v_min: float,
    v_max: float,
    a_min: float,
    a_max: float,
    v0: float = 0.0,
    v1: float = 0.0,
) -> AxisProfile:
    """The time-optimal transfer (p0, v0) → (p1, v1) on one axis under the bounds.

    Candidates are the trapezoids at v̄ and v̲ and the triangles whose peak lies within the
    velocity bounds; the fastest valid one is returned. ``v0``/``v1`` must be within bounds.
    """
    if not (v_min < 0 < v_max and a_min < 0 < a_max):
        raise ValueError("need v_min < 0 < v_max and a_min < 0 < a_max")
    v0 = float(np.clip(v0, v_min, v_max))
    v1 = float(np.clip(v1, v_min, v_max))
    if abs(p1 - p0) < 1e-12 and abs(v1 - v0) < 1e-12:
        return AxisProfile(p0=p0, v0=v0, durations=(), accels=())
    best: AxisProfile | None = None
    cruise = [v_max, v_min] + [
        vp for vp in _peak_candidates(p0, v0, p1, v1, a_min, a_max) if v_min <= vp <= v_max
    ]
    for vc in cruise:
        prof = _profile_for_cruise(p0, v0, p1, v1, vc, a_min, a_max)
        if prof is not None and (best is None or prof.duration < best.duration):
            best = prof
    if best is None:  # numerically degenerate: fall back to the nearest triangle
        raise ValueError(f"no bang-coast-bang profile from ({p0}, {v0}) to ({p1}, {v1})")
    return best


def axis_with_duration(
    p0: float,
    p1: float,
    duration: float,
    v_min: float,
    v_max: float,
    a_min: float,
    a_max: float,
    v0: float = 0.0,
    v1: float = 0.0,
) -> AxisProfile:
    """A transfer (p0, v0) → (p1, v1) that takes exactly ``duration`` (>= the minimum time).

    The cruise velocity is lowered from the optimum towards zero by bisection until T(v_c) equals
    ``duration``. If that is impossible (the boundary velocities force a longer or shorter
    motion) and v1 = 0, the time-optimal profile is followed by a hold at rest.
    """
    fastest = min_time_axis(p0, p1, v_min, v_max, a_min, a_max, v0, v1)
    if duration <= fastest.duration + 1e-9:
        return fastest
    if abs(p1 - p0) < 1e-12 and abs(v0) < 1e-12 and abs(v1) < 1e-12:
        return AxisProfile(p0=p0, v0=0.0, durations=(duration,), accels=(0.0,))
    v_opt = v0 + fastest.accels[0] * fastest.durations[0]  # cruise (or peak) velocity
    sign = 1.0 if v_opt >= 0 else -1.0
    lo, hi = 1e-9, abs(v_opt)  # |v_c| range; T decreases with |v_c| on this branch
    lo_prof = _profile_for_cruise(p0, v0, p1, v1, sign * lo, a_min, a_max)
    if lo_prof is None or lo_prof.duration < duration:
        if abs(v1) < 1e-12:
            return AxisProfile(p0=p0, v0=v0, durations=fastest.durations + (duration
                               - fastest.duration,), accels=fastest.accels + (0.0,))
        raise ValueError(f"cannot stretch the transfer to {duration} s")
    prof = fastest
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        cand = _profile_for_cruise(p0, v0, p1, v1, sign * mid, a_min, a_max)
        if cand is None or cand.duration > duration:
            lo = mid
        else:
            hi = mid
            prof = cand
        if hi - lo < 1e-12:
            break
    # absorb the last bisection residual (< 1e-9 s) in a hold if the end is at rest
    gap = duration - prof.duration
    if gap > 0 and abs(v1) < 1e-12:
        prof = AxisProfile(prof.p0, prof.v0, prof.durations + (gap,), prof.accels + (0.0,))
    return prof


@dataclass(frozen=True)
class MotionPrimitive:
    """A synchronised three-axis transfer: one :class:`AxisProfile` per ENU axis."""

    axes: tuple[AxisProfile, AxisProfile, AxisProfile]

    @property
    def duration(self) -> float:
        return max(ax.duration for ax in self.axes)

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a), each (len(t), 3), at times ``t`` from the start of the primitive."""
        parts = [ax.sample(t) for ax in self.axes]
        return tuple(np.stack([part[i] for part in parts], axis=1) for i in range(3))  # type: ignore[return-value]


def _bounds(limits: Limits, axis: int) -> tuple[float, float, float, float]:
    vel, acc = limits.velocity, limits.acceleration
    return vel.min[axis], vel.max[axis], acc.min[axis], acc.max[axis]


def plan_motion(
    start: Sequence[float],
    goal: Sequence[float],
    limits: Limits,
    duration: float | None = None,
    v_start: Sequence[float] = (0.0, 0.0, 0.0),
    v_goal: Sequence[float] = (0.0, 0.0, 0.0),
) -> MotionPrimitive:
    """Synchronised transfer start → goal: every axis takes T = max(duration, max_j T_j*)."""
    fastest = [
        min_time_axis(start[j], goal[j], *_bounds(limits, j), v0=v_start[j], v1=v_goal[j])
        for j in range(3)
    ]
    total = max([duration or 0.0] + [ax.duration for ax in fastest])
    axes = tuple(
        axis_with_duration(start[j], goal[j], total, *_bounds(limits, j),
                           v0=v_start[j], v1=v_goal[j])
        for j in range(3)
    )
    return MotionPrimitive(axes=axes)  # type: ignore[arg-type]


def flight_time(start: Sequence[float], goal: Sequence[float], limits: Limits) -> float:
    """Rest-to-rest synchronised flight time T = max_j T_j* (the MILP weight w_ij|d, eq. 4a)."""
    return max(
        min_time_axis(start[j], goal[j], *_bounds(limits, j)).duration for j in range(3)
    )


def rest_to_rest_time(distance: float, v_max: float, a_up: float, a_down: float) -> float:
    """Closed form of a rest-to-rest transfer over ``distance`` >= 0 (trapezoid or triangle)."""
    c = 0.5 * (1.0 / a_up + 1.0 / a_down)
    if distance >= v_max * v_max * c:
        return distance / v_max + v_max * c
    return 2.0 * c * math.sqrt(distance / c) if distance > 0 else 0.0
