"""The drag estimate through a disturbance: physical bounds (0.1–2.0 /s), freeze / thaw with a
reason, and a shove on the simulated PX4-like plant of test_drag: frozen while the vehicle is
pushed off and pulled back, k ends within 10 % of its value before; unfrozen it is dragged off."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_drag import A_MAX, DT, EVERY, KI, KP, KV, plan

from vehicles.drag import PHYSICAL_K_MAX, PHYSICAL_K_MIN, DragEstimator

V = np.array([1.0, 0.0, 0.0])
P0 = np.zeros(3)


def _feed(est: DragEstimator, t0: float, seconds: float, offset: float) -> float:
    """Samples at 20 Hz of a vehicle ``offset`` m behind (negative: ahead of) a plan moving
    at 1 m/s; returns the time after the last one."""
    t = t0
    for _ in range(int(seconds * 20)):
        est.update(t, P0, V, P0 - offset * V)
        t += 0.05
    return t


def test_k_stays_within_the_physical_range() -> None:
    """Flown ahead of the plan for a minute (a pull-back): k stops at the 0.1 /s floor, not at
    ~0; behind it for a minute: at 2.0 /s, not beyond; a vehicle started without feed-forward
    (k0 = 0) may stay at 0, and rises from there."""
    ahead = DragEstimator(1.0, max_rate=1.0)
    _feed(ahead, 0.0, 60.0, -0.75)
    assert ahead.k == pytest.approx(PHYSICAL_K_MIN)
    behind = DragEstimator(1.0, max_rate=1.0)
    _feed(behind, 0.0, 60.0, 0.75)
    assert behind.k == pytest.approx(PHYSICAL_K_MAX)
    off = DragEstimator(0.0, adapt=False)
    _feed(off, 0.0, 10.0, -0.75)
    assert off.k == 0.0 and off.k_min == 0.0
    rising = DragEstimator(None)
    _feed(rising, 0.0, 10.0, 0.5)
    assert rising.k > 0.5


def test_freeze_holds_k_and_says_why_until_thawed() -> None:
    est = DragEstimator(1.0)
    t = _feed(est, 0.0, 5.0, 0.0)
    k, n = est.k, est.estimate().samples
    est.freeze("uav3 deviated 1.4 m (recovery)")
    assert est.frozen_reason == "uav3 deviated 1.4 m (recovery)"
    t = _feed(est, t, 20.0, -0.75)  # would pull k down at 0.25 /s per s
    e = est.estimate()
    assert est.k == k and e.samples == n and e.frozen == "uav3 deviated 1.4 m (recovery)"
    assert math.isnan(e.lag)  # the window holds nothing from the frozen time
    est.freeze("replanning")  # a second reason replaces the first
    assert est.frozen_reason == "replanning"
    est.thaw()
    assert est.frozen_reason is None and est.estimate().frozen is None
    _feed(est, t, 5.0, -0.75)
    assert est.k < k and est.estimate().samples > n  # adapting again


def _shoved(est: DragEstimator, *, freeze: bool, k_drag: float = 1.0, seconds: float = 120.0,
            shove_at: float = 60.0, shove: float = 12.0, shove_for: float = 0.6,
            eta: float = 0.2, settle: float = 1.0) -> tuple[float, float]:
    """The 8 m square of test_drag with a push ``shove`` m/s² along the track for ``shove_for`` s at
    ``shove_at``; with ``freeze`` the estimate is frozen from the push until the vehicle has
    been back within ``eta`` of its plan for ``settle`` s (as the monitor does). Returns
    (k before, k at the end)."""
    p, v, integ = np.zeros(2), np.zeros(2), np.zeros(2)
    sp = (np.zeros(2), np.zeros(2), np.zeros(2))
    k_before = math.nan
    settled_since: float | None = None
    for i in range(int(seconds / DT)):
        t = i * DT
        pr, vr, ar = plan(t)
        pushing = shove_at <= t < shove_at + shove_for
        if i % EVERY == 0:
            if freeze:
                near = float(np.linalg.norm(pr - p)) < eta and not pushing
                settled_since = (settled_since if settled_since is not None else t) \
                    if near else None
                if pushing and est.frozen_reason is None:
                    est.freeze("shoved")
                elif est.frozen_reason and settled_since is not None and \
                        t - settled_since >= settle:
                    est.thaw()
            est.update(t, pr, vr, p)
            sp = (pr, vr, est.apply(ar, vr))
        if math.isnan(k_before) and t >= shove_at:
            k_before = est.k
        p_sp, v_ff, a_ff = sp
        v_err = v_ff + KP * (p_sp - p) - v
        integ += KI * v_err * DT
        u = a_ff + KV * v_err + integ
        norm = np.linalg.norm(u)
        if norm > A_MAX:
            u *= A_MAX / norm
        # the push acts along the track, forwards: the vehicle overshoots its plan and is
        # pulled back, which the estimator (unfrozen) reads as too much feed-forward
        speed = float(np.linalg.norm(vr))
        push = shove * vr / speed if pushing and speed > 0 else np.zeros(2)
        v += (u - k_drag * v + push) * DT
        p += v * DT
    return k_before, est.k


def test_a_shove_leaves_the_frozen_estimate_within_ten_percent() -> None:
    """A 12 m/s² push along the track for 0.6 s: 6 s later (recovered, settled, thawed) the
    frozen estimate is within 10 % of its value before; the unfrozen one read the pull-back as
    drag and lost over 20 % (it recovers only over the next minute), inside the bounds."""
    before, after = _shoved(DragEstimator(1.0), freeze=True, seconds=66.0)
    assert after == pytest.approx(before, rel=0.10), (before, after)
    before_u, unfrozen = _shoved(DragEstimator(1.0), freeze=False, seconds=66.0)
    assert unfrozen < 0.8 * before_u, (before_u, unfrozen)
    assert PHYSICAL_K_MIN <= unfrozen <= PHYSICAL_K_MAX
