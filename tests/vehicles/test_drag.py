"""The drag feed-forward estimator on a simulated plant: linear drag (v̇ = u − k_d·v) under a
PX4-like cascade (position P 0.95 → velocity PI 1.8 / 0.4 with acceleration feed-forward,
acceleration limited to 5 m/s²), 20 Hz setpoints and telemetry, an 8 m square flown at 1 m/s.
Without feed-forward the flown path lags the plan; with the estimator the residual best-fit lag
goes to ~0, also with PX4-like estimator wander, and hover wander does not move k."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicles.drag import DragEstimator

KP, KV, KI, A_MAX = 0.95, 1.8, 0.4, 5.0  # MPC_XY_P, MPC_XY_VEL_P_ACC, MPC_XY_VEL_I_ACC
DT, EVERY = 0.01, 5  # plant step; setpoints/telemetry every 5 steps (20 Hz)
SIDE, SPEED, ACCEL = 8.0, 1.0, 0.7
LEG_T = SIDE / SPEED + SPEED / ACCEL


def plan(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A square flown leg by leg with a trapezoidal speed profile (stop at each corner)."""
    corners = np.array([[0, 0], [SIDE, 0], [SIDE, SIDE], [0, SIDE]], float)
    k = int(t // LEG_T) % 4
    tau = t % LEG_T
    a0, a1 = corners[k], corners[(k + 1) % 4]
    d = (a1 - a0) / SIDE
    ta = SPEED / ACCEL
    if tau < ta:
        s, v, a = 0.5 * ACCEL * tau ** 2, ACCEL * tau, ACCEL
    elif tau < LEG_T - ta:
        s, v, a = 0.5 * ACCEL * ta ** 2 + SPEED * (tau - ta), SPEED, 0.0
    else:
        r = LEG_T - tau
        s, v, a = SIDE - 0.5 * ACCEL * r ** 2, ACCEL * r, -ACCEL
    return a0 + d * s, d * v, d * a


def fly(estimator: DragEstimator, *, k_drag: float = 1.0, seconds: float = 120.0,
        wander: float = 0.0, hover: bool = False, seed: int = 1) -> np.ndarray:
    """Rows (t, p*, p) of the telemetry the ground station sees."""
    rng = np.random.default_rng(seed)
    p, v, integ, w = np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
    rows = []
    sp = (np.zeros(2), np.zeros(2), np.zeros(2))
    for i in range(int(seconds / DT)):
        t = i * DT
        pr, vr, ar = (np.zeros(2),) * 3 if hover else plan(t)
        # the estimate wanders (Ornstein-Uhlenbeck, std `wander`, 5 s): PX4 tracks it
        w += -w * DT / 5.0 + wander * math.sqrt(2 * DT / 5.0) * rng.standard_normal(2)
        p_est = p + w
        if i % EVERY == 0:
            estimator.update(t, pr, vr, p_est)
            sp = (pr, vr, estimator.apply(ar, vr))
            rows.append((t, *pr, *p_est))
        p_sp, v_ff, a_ff = sp
        v_err = v_ff + KP * (p_sp - p_est) - v
        integ += KI * v_err * DT
        u = a_ff + KV * v_err + integ
        norm = np.linalg.norm(u)
        if norm > A_MAX:
            u *= A_MAX / norm
        v += (u - k_drag * v) * DT
        p += v * DT
    return np.array(rows)


_GRID = np.arange(-2.0, 130.0, 0.005)
_PLAN = np.array([plan(x)[0] for x in _GRID])


def best_fit_lag(rows: np.ndarray, since: float) -> float:
    """τ minimising mean |p(t) − p*(t − τ)|² over the samples after ``since``."""
    sel = rows[rows[:, 0] >= since]
    t, flown = sel[:, 0], sel[:, 3:5]
    taus = np.arange(-0.5, 1.5, 0.01)
    cost = []
    for tau in taus:
        ref = np.column_stack([np.interp(t - tau, _GRID, _PLAN[:, i]) for i in range(2)])
        cost.append(np.mean(np.sum((flown - ref) ** 2, axis=1)))
    return float(taus[int(np.argmin(cost))])


def test_without_feed_forward_the_plant_lags() -> None:
    rows = fly(DragEstimator(0.0, adapt=False))
    assert best_fit_lag(rows, 80.0) > 0.25


@pytest.mark.parametrize("k0", [0.0, 0.5, 2.0])
def test_the_residual_lag_goes_to_zero(k0: float) -> None:
    est = DragEstimator(k0)
    rows = fly(est)
    assert abs(best_fit_lag(rows, 80.0)) <= 0.05
    assert est.k == pytest.approx(1.0, abs=0.2)  # k_d, plus what the corners ask
    assert abs(est.lag) < 0.05


def test_a_lighter_drag_is_found_too() -> None:
    est = DragEstimator(0.0)
    rows = fly(est, k_drag=0.4)
    assert abs(best_fit_lag(rows, 80.0)) <= 0.05 and est.k == pytest.approx(0.45, abs=0.15)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_estimator_wander_leaves_a_small_lag(seed: int) -> None:
    """PX4-like wander of the position estimate (0.3 m): k stays bounded and useful."""
    est = DragEstimator(0.0)
    rows = fly(est, wander=0.3, seed=seed)
    assert abs(best_fit_lag(rows, 80.0)) <= 0.1
    assert 0.6 <= est.k <= 1.6


def test_hover_wander_does_not_move_k() -> None:
    est = DragEstimator(0.7)
    fly(est, hover=True, wander=0.35, seconds=60.0)
    assert est.k == 0.7 and math.isnan(est.lag)


def test_bounds_rate_and_api() -> None:
    est = DragEstimator(0.5, k_max=0.8, max_rate=0.1)
    p_ref = np.array([0.0, 0.0, 0.0])
    v_ref = np.array([1.0, 0.0, 0.0])
    est.update(0.0, p_ref, v_ref, p_ref)
    for i in range(1, 200):  # flying 0.75 m behind (clipped error), 10 s
        est.update(i * 0.05, p_ref, v_ref, p_ref - [5.0, 0, 0])
        if i == 20:  # 1 s in: at most max_rate · 1 s
            assert est.k <= 0.5 + 0.1 + 1e-9
    assert est.k == 0.8  # bounded
    row = np.array([0, 0, 0, 1.0, 2.0, 0.0, 0.1, 0.0, 0.0, 0.3, 0.0])
    out = est.apply_row(row)
    assert np.allclose(out[6:9], [0.1 + 0.8, 1.6, 0.0]) and np.allclose(row[6], 0.1)
    assert np.allclose(est.apply([0, 0, 1.0], [1.0, 0, 0]), [0.8, 0, 1.0])
    est.update(100.0, p_ref, v_ref, [math.nan, 0, 0])  # ignored
    assert est.estimate().k == 0.8
    est.reset(0.2)
    assert est.k == 0.2 and math.isnan(est.lag)
    with pytest.raises(ValueError):
        DragEstimator(-1.0)
    with pytest.raises(ValueError):
        DragEstimator(math.inf)
