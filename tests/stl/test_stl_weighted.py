"""Weighted STL (paper §4.4, §5.4): scales, hand values, reduction to STL with equal weights."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_stl_reference import formulas, signals

from planning.stl import (
    And,
    Formula,
    HalfSpace,
    Interval,
    Or,
    robustness,
    robustness_signal,
    smooth_robustness,
    smooth_robustness_signal,
    weighted_robustness,
    weighted_robustness_signal,
    weighted_smooth_robustness,
)
from planning.stl.formula import Always, Eventually
from planning.stl.weighted import conjunction_scales

X = HalfSpace("a", (1, 0, 0))
Y = HalfSpace("a", (0, 1, 0))


def point(x: float, y: float) -> dict[str, np.ndarray]:
    return {"a": np.array([[x, y, 0.0]])}


def test_scales_equal_weights_are_one_and_hand_values():
    pos, neg = conjunction_scales([2.0, 2.0, 2.0])
    np.testing.assert_allclose(pos, 1.0)
    np.testing.assert_allclose(neg, 1.0)
    pos, neg = conjunction_scales([1.0, 3.0])  # w̄ = (1/4, 3/4)
    np.testing.assert_allclose(pos, [1.5, 0.5])  # (1 − w̄)/(1 − 1/2)
    np.testing.assert_allclose(neg, [0.5, 1.5])  # 2 w̄
    assert conjunction_scales([7.0]) == (np.ones(1), np.ones(1))
    with pytest.raises(ValueError):
        conjunction_scales([1.0, 0.0])


def test_weighted_conjunction_hand_values():
    phi = And((X, Y), weights=(1.0, 3.0))
    # ρ = (2, −1): scaled (2·1.5, −1·1.5) -> −1.5 ; unweighted −1
    assert weighted_robustness(phi, point(2, -1)) == pytest.approx(-1.5)
    assert robustness(phi, point(2, -1)) == pytest.approx(-1.0)
    # ρ = (2, 1): (3, 0.5): the important argument's margin counts less
    assert weighted_robustness(phi, point(2, 1)) == pytest.approx(0.5)
    # ρ = (−2, 1): (−1, 0.5)
    assert weighted_robustness(phi, point(-2, 1)) == pytest.approx(-1.0)


def test_weighted_disjunction_is_the_de_morgan_dual():
    phi = Or((X, Y), weights=(1.0, 3.0))
    # ρ = (2, 1): positive args scaled by Q = (0.5, 1.5): max(1, 1.5)
    assert weighted_robustness(phi, point(2, 1)) == pytest.approx(1.5)
    dual = -weighted_robustness(And((~X, ~Y), weights=(1.0, 3.0)), point(2, 1))
    assert weighted_robustness(phi, point(2, 1)) == pytest.approx(dual)


def test_weighted_always_weights_times():
    p = {"a": np.array([[2.0, 0, 0], [1.0, 0, 0]])}
    phi = Always(X, Interval(0, 1), weights=(1.0, 3.0))
    # k = 0: (2·1.5, 1·0.5) -> 0.5 ; k = 1: window {1} alone, offset 0 scale 1.5 -> 1.5
    np.testing.assert_allclose(weighted_robustness_signal(phi, p), [0.5, 1.5])
    ev = Eventually(X, Interval(0, 1), weights=(1.0, 3.0))
    # ◇ dual: positive scaled by Q = (0.5, 1.5): max(1, 1.5)
    assert weighted_robustness(ev, p) == pytest.approx(1.5)


def _with_weights(phi: Formula, value: float) -> Formula:
    """The same tree with every weight set to ``value``."""
    from dataclasses import fields, replace

    changes = {}
    for f in fields(phi):
        v = getattr(phi, f.name)
        if isinstance(v, Formula):
            changes[f.name] = _with_weights(v, value)
        elif f.name == "args":
            changes[f.name] = tuple(_with_weights(a, value) for a in v)
    if hasattr(phi, "weights"):
        n = len(phi.args) if hasattr(phi, "args") else phi.interval.length
        changes["weights"] = (value,) * n
    return replace(phi, **changes) if changes else phi


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(weighted=True), signals(), st.floats(0.1, 10))
def test_equal_weights_give_the_unweighted_robustness(phi, x, value):
    equal = _with_weights(phi, value)
    np.testing.assert_allclose(
        weighted_robustness_signal(equal, x), robustness_signal(phi, x), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        smooth_robustness_signal(equal, x, 5.0, weighted=True),
        smooth_robustness_signal(phi, x, 5.0),
        rtol=1e-12,
        atol=1e-12,
    )


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(weighted=True), signals())
def test_weights_never_change_satisfaction(phi, x):
    plain = robustness_signal(phi, x)
    weighted = weighted_robustness_signal(phi, x)
    assert np.all(np.sign(weighted) == np.sign(plain))


def test_smooth_weighted_tends_to_exact_weighted():
    phi = And((X.always(0, 3), Y.eventually(0, 3)), weights=(1.0, 4.0))
    rng = np.random.default_rng(2)
    p = {"a": rng.uniform(-2, 2, (8, 3))}
    exact = weighted_robustness(phi, p)
    errors = [abs(weighted_smooth_robustness(phi, p, lam) - exact) for lam in (2, 20, 2000)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-2


def test_weighted_smooth_casadi_matches_numpy():
    phi = And((X.always(0, 3, weights=(1, 2, 3, 4)), Y.eventually(1, 4)), weights=(1.0, 4.0))
    rng = np.random.default_rng(7)
    p = rng.uniform(-2, 2, (9, 3))
    sym = ca.SX.sym("a", 9, 3)
    expr = weighted_smooth_robustness(phi, {"a": sym}, 10.0)
    got = float(ca.Function("f", [sym], [expr])(p))
    assert got == pytest.approx(weighted_smooth_robustness(phi, {"a": p}, 10.0), abs=1e-12)
    assert got != pytest.approx(smooth_robustness(phi, {"a": p}, 10.0), abs=1e-6)
