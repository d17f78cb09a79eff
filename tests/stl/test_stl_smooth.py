"""Smooth robustness (paper §4.3): soundness, asymptotic completeness, numpy vs CasADi."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planning.stl import (
    HalfSpace,
    InBox,
    MinDistance,
    OutsideBox,
    robustness,
    smooth_robustness,
    smooth_robustness_signal,
)
from planning.stl.smooth import SmoothEvaluator

values = arrays(np.float64, st.integers(1, 40), elements=st.floats(-20, 20, width=64))
lambdas = st.floats(0.1, 1000)


def evaluator(lam: float) -> SmoothEvaluator:
    return SmoothEvaluator({"a": np.zeros((1, 3))}, lam)


@settings(max_examples=200, deadline=None)
@given(values, lambdas)
def test_softmin_is_sound_and_within_log_n_over_lambda(x, lam):
    got = float(np.asarray(evaluator(lam).softmin_reduce(x)).reshape(-1)[0])
    assert got <= x.min() + 1e-12
    assert got >= x.min() - math.log(len(x)) / lam - 1e-9


@settings(max_examples=200, deadline=None)
@given(values, lambdas)
def test_softmax_is_sound_and_within_n_over_e_lambda(x, lam):
    """Σρe^{λρ}/Σe^{λρ} is a convex combination: <= max; max − it <= (n−1)/(eλ)."""
    got = float(np.asarray(evaluator(lam).softmax_reduce(x)).reshape(-1)[0])
    assert got <= x.max() + 1e-12
    assert got >= x.max() - (len(x) - 1) / (math.e * lam) - 1e-9


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 5), st.integers(1, 20)),
              elements=st.floats(-20, 20, width=64)), lambdas)
def test_elementwise_soft_min_max_are_sound(stack, lam):
    ev = evaluator(lam)
    rows = list(stack)
    assert np.all(ev.softmin_elementwise(rows) <= stack.min(axis=0) + 1e-12)
    assert np.all(ev.softmax_elementwise(rows) <= stack.max(axis=0) + 1e-12)


def test_smooth_approaches_exact_as_lambda_grows():
    rng = np.random.default_rng(3)
    p = {"a": rng.uniform(-2, 2, (60, 3)), "b": rng.uniform(-2, 2, (60, 3))}
    box = InBox("a", (-1, -1, -1), (1, 1, 1))
    phi = box.always(0, 5).eventually(0, 40) & MinDistance("a", "b", 0.2).always(0, 59)
    exact = robustness(phi, p)
    errors = [abs(smooth_robustness(phi, p, lam, stable_windows=True) - exact)
              for lam in (1, 10, 100, 1000, 10000)]
    assert all(e2 <= e1 for e1, e2 in zip(errors, errors[1:], strict=False))
    assert errors[0] > 1.0
    assert errors[2] < 1e-3


def test_shared_and_stable_windows_agree_at_moderate_lambda():
    rng = np.random.default_rng(4)
    p = {"a": rng.uniform(-3, 3, (80, 3))}
    phi = InBox("a", (-1, -1, -1), (1, 1, 1)).always(0, 9).eventually(0, 70)
    sig = smooth_robustness_signal(phi, p, 10.0)
    stable = smooth_robustness_signal(phi, p, 10.0, stable_windows=True)
    np.testing.assert_allclose(sig, stable, rtol=1e-12, atol=1e-12)


def test_no_overflow_for_far_signals():
    """300 m away with λ = 10: e^{3000} would overflow without the shifts."""
    p = {"a": np.full((30, 3), 300.0), "b": np.zeros((30, 3))}
    box = InBox("a", (-1, -1, -1), (1, 1, 1))
    phi = box.always(0, 4).eventually(0, 25) & OutsideBox("a", (0, 0, 0), (1, 1, 1)).always(0, 29)
    for stable in (False, True):
        sig = smooth_robustness_signal(phi, p, 10.0, stable_windows=stable)
        assert np.all(np.isfinite(sig))
        assert np.all(sig <= robustness(phi, p) + 1e-9)
    # 3 faces at −299 per sample, 5 samples per window, fewer where clipped at the end
    samples = np.minimum(5, 30 - np.arange(30))
    for stable in (False, True):
        np.testing.assert_allclose(
            smooth_robustness_signal(box.always(0, 4), p, 10.0, stable_windows=stable),
            -299.0 - np.log(3 * samples) / 10.0,
        )


def test_shared_windows_stay_sound_when_a_range_spreads_beyond_700_over_lambda():
    x = np.zeros((20, 3))
    x[:10, 0] = -100.0  # far outside the box early, inside later: spread 101 m, λ = 100
    p = {"a": x}
    phi = HalfSpace("a", (-1, 0, 0), -1.0).always(0, 3)  # μ = 1 − x
    sig = smooth_robustness_signal(phi, p, 100.0)
    exact = np.array([robustness(phi, p, k) for k in range(20)])
    assert np.all(np.isfinite(sig))
    assert np.all(sig <= exact + 1e-12)


def test_casadi_matches_numpy_and_gradient_is_finite_at_coincident_drones():
    rng = np.random.default_rng(5)
    k = 25
    pa = rng.uniform(-2, 2, (k, 3))
    pb = pa.copy()  # drones on top of each other: ‖Δ‖ = 0
    pb[10:] += 1.5
    phi = (MinDistance("a", "b", 0.5).always(0, 24)
           & InBox("a", (-2, -2, -2), (2, 2, 2)).always(0, 3).eventually(0, 20))
    sa, sb = ca.SX.sym("a", k, 3), ca.SX.sym("b", k, 3)
    expr = smooth_robustness(phi, {"a": sa, "b": sb}, 10.0)
    x = ca.vertcat(ca.vec(sa), ca.vec(sb))
    fn = ca.Function("f", [x], [expr, ca.gradient(expr, x)])
    value, grad = fn(np.concatenate([pa.reshape(-1, order="F"), pb.reshape(-1, order="F")]))
    assert float(value) == pytest.approx(smooth_robustness(phi, {"a": pa, "b": pb}, 10.0),
                                         abs=1e-12)
    assert np.all(np.isfinite(np.asarray(grad)))


def test_casadi_mixes_symbols_and_fixed_numeric_positions():
    rng = np.random.default_rng(6)
    pa, pb = rng.uniform(-2, 2, (15, 3)), rng.uniform(-2, 2, (15, 3))
    phi = MinDistance("a", "b", 0.5).always(0, 14)
    sa = ca.SX.sym("a", 15, 3)
    expr = smooth_robustness(phi, {"a": sa, "b": pb}, 10.0)
    got = float(ca.Function("f", [sa], [expr])(pa))
    assert got == pytest.approx(smooth_robustness(phi, {"a": pa, "b": pb}, 10.0), abs=1e-12)


def test_smoothing_must_be_positive():
    with pytest.raises(ValueError, match="positive"):
        smooth_robustness(HalfSpace("a", (1, 0, 0)), {"a": np.zeros((2, 3))}, 0.0)
