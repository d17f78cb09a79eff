"""Property tests: the vectorised semantics against plain recursive references of the paper's
definitions (§4.2 exact, §4.3 smooth, §4.4 weighted), on random formulas and signals."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planning.stl import (
    Always,
    And,
    Eventually,
    Formula,
    HalfSpace,
    Implies,
    InBox,
    Interval,
    MinDistance,
    Next,
    Not,
    Or,
    OutsideBox,
    PlaneBand,
    Until,
    robustness_signal,
    smooth_robustness_signal,
    weighted_robustness_signal,
)
from planning.stl.predicates import SMOOTH_NORM_OFFSET
from planning.stl.smooth import SmoothEvaluator, Smoothing
from planning.stl.weighted import conjunction_scales

VEHICLES = ("a", "b")
SETTINGS = settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)

# ---- strategies ---------------------------------------------------------------------------------

coord = st.floats(-3, 3, allow_nan=False, allow_infinity=False)
vec = st.tuples(coord, coord, coord)
vehicle = st.sampled_from(VEHICLES)


@st.composite
def boxes(draw):
    lo = draw(vec)
    size = draw(st.tuples(*[st.floats(0.1, 3)] * 3))
    return lo, tuple(lo[i] + size[i] for i in range(3))


@st.composite
def predicates(draw):
    kind = draw(st.sampled_from(["in", "out", "dist", "band", "half"]))
    v = draw(vehicle)
    if kind in ("in", "out"):
        lo, hi = draw(boxes())
        return InBox(v, lo, hi) if kind == "in" else OutsideBox(v, lo, hi)
    if kind == "dist":
        return MinDistance("a", "b", draw(st.floats(0.1, 2)))
    normal = draw(vec.filter(lambda n: sum(c * c for c in n) > 0.01))
    if kind == "band":
        lower = draw(st.floats(-2, 2))
        return PlaneBand(v, draw(vec), normal, lower, lower + draw(st.floats(0.1, 3)))
    return HalfSpace(v, normal, draw(st.floats(-2, 2)))


intervals = st.tuples(st.integers(0, 3), st.integers(0, 4)).map(
    lambda ab: Interval(ab[0], ab[0] + ab[1])
)


def _weights(draw, n, weighted):
    if not weighted:
        return None
    return tuple(draw(st.lists(st.floats(0.2, 5), min_size=n, max_size=n)))


def formulas(negation: bool = True, weighted: bool = False, max_leaves: int = 6):
    def extend(children):
        @st.composite
        def node(draw):
            kind = draw(
                st.sampled_from(
                    ["and", "or", "always", "eventually", "next", "until"]
                    + (["not", "implies"] if negation else [])
                )
            )
            if kind in ("and", "or"):
                args = tuple(draw(st.lists(children, min_size=1, max_size=3)))
                w = _weights(draw, len(args), weighted)
                return And(args, weights=w) if kind == "and" else Or(args, weights=w)
            if kind in ("always", "eventually"):
                interval = draw(intervals)
                w = _weights(draw, interval.length, weighted)
                cls = Always if kind == "always" else Eventually
                return cls(draw(children), interval, weights=w)
            if kind == "next":
                return Next(draw(children), draw(st.integers(0, 3)))
            if kind == "until":
                return Until(draw(children), draw(children), draw(intervals))
            if kind == "not":
                return Not(draw(children))
            return Implies(draw(children), draw(children))

        return node()

    # always an operator on top (a bare predicate tests little)
    return extend(st.recursive(predicates(), extend, max_leaves=max_leaves))


@st.composite
def signals(draw):
    k = draw(st.integers(2, 14))
    return {
        v: draw(arrays(np.float64, (k, 3), elements=st.floats(-4, 4, width=64)))
        for v in VEHICLES
    }


# ---- references -------------------------------------------------------------------------------


def _terms(pred, x, k):
    p = x[pred.vehicle_ids[0]][k] if not isinstance(pred, MinDistance) else None
    if isinstance(pred, InBox):
        return "min", [p[j] - pred.lo[j] for j in range(3)] + [pred.hi[j] - p[j] for j in range(3)]
    if isinstance(pred, OutsideBox):
        return "max", [pred.lo[j] - p[j] for j in range(3)] + [p[j] - pred.hi[j] for j in range(3)]
    if isinstance(pred, MinDistance):
        return "dist", float(np.linalg.norm(x[pred.vehicle][k] - x[pred.other][k])) - pred.gamma
    if isinstance(pred, PlaneBand):
        d = sum(pred.normal[j] * (p[j] - pred.point[j]) for j in range(3))
        return "min", [d - pred.lower, pred.upper - d]
    return "min", [sum(pred.normal[j] * p[j] for j in range(3)) - pred.offset]


def _window(k, interval, length):
    last = length - 1
    return list(range(min(k + interval.a, last), min(k + interval.b, last) + 1))


def _scales(weights, n, dual):
    pos, neg = conjunction_scales(weights)
    return (neg, pos) if dual else (pos, neg)


def ref_exact(f: Formula, x, k: int, length: int, weighted: bool = False) -> float:
    r = lambda g, t: ref_exact(g, x, t, length, weighted)  # noqa: E731
    if isinstance(f, MinDistance):
        return _terms(f, x, k)[1]
    if isinstance(f, InBox | OutsideBox | PlaneBand | HalfSpace):
        kind, terms = _terms(f, x, k)
        return min(terms) if kind == "min" else max(terms)
    if isinstance(f, Not):
        return -r(f.child, k)
    if isinstance(f, Implies):
        return r(Or((Not(f.left), f.right)), k)
    if isinstance(f, And | Or):
        vals = [r(a, k) for a in f.args]
        if weighted and f.weights is not None:
            pos, neg = _scales(f.weights, len(vals), isinstance(f, Or))
            vals = [(pos[i] if v > 0 else neg[i]) * v for i, v in enumerate(vals)]
        return min(vals) if isinstance(f, And) else max(vals)
    if isinstance(f, Always | Eventually):
        idx = _window(k, f.interval, length)
        vals = [r(f.child, j) for j in idx]
        if weighted and f.weights is not None:
            pos, neg = _scales(f.weights, f.interval.length, isinstance(f, Eventually))
            vals = [(pos[i] if v > 0 else neg[i]) * v for i, v in enumerate(vals)]
        return min(vals) if isinstance(f, Always) else max(vals)
    if isinstance(f, Next):
        return r(f.child, min(k + f.steps, length - 1))
    if isinstance(f, Until):
        return max(
            min(r(f.right, j), min(r(f.left, i) for i in range(k, j + 1)))
            for j in _window(k, f.interval, length)
        )
    raise TypeError(f)


def softmin(values, lam):
    m = min(values)
    return m - math.log(sum(math.exp(-lam * (v - m)) for v in values)) / lam


def softmax(values, lam):
    m = max(values)
    w = [math.exp(lam * (v - m)) for v in values]
    return sum(v * wi for v, wi in zip(values, w, strict=True)) / sum(w)


def ref_smooth(f: Formula, x, k: int, length: int, lam: float) -> float:
    """Plain recursion of §4.3 (no flattening, no shared sums)."""
    r = lambda g, t: ref_smooth(g, x, t, length, lam)  # noqa: E731
    if isinstance(f, MinDistance):
        d = x[f.vehicle][k] - x[f.other][k]
        delta = SMOOTH_NORM_OFFSET
        return math.sqrt(float(d @ d) + delta**2) - delta - f.gamma
    if isinstance(f, InBox | OutsideBox | PlaneBand | HalfSpace):
        kind, terms = _terms(f, x, k)
        return softmin(terms, lam) if kind == "min" else softmax(terms, lam)
    if isinstance(f, Not):
        return -r(f.child, k)
    if isinstance(f, Implies):
        return softmax([-r(f.left, k), r(f.right, k)], lam)
    if isinstance(f, And):
        return softmin([r(a, k) for a in f.args], lam)
    if isinstance(f, Or):
        return softmax([r(a, k) for a in f.args], lam)
    if isinstance(f, Always):
        return softmin([r(f.child, j) for j in _window(k, f.interval, length)], lam)
    if isinstance(f, Eventually):
        return softmax([r(f.child, j) for j in _window(k, f.interval, length)], lam)
    if isinstance(f, Next):
        return r(f.child, min(k + f.steps, length - 1))
    if isinstance(f, Until):
        return softmax(
            [
                softmin([r(f.right, j), softmin([r(f.left, i) for i in range(k, j + 1)], lam)], lam)
                for j in _window(k, f.interval, length)
            ],
            lam,
        )
    raise TypeError(f)


# ---- tests ----------------------------------------------------------------------------------


@SETTINGS
@given(formulas(), signals())
def test_exact_matches_recursive_definition(phi, x):
    length = len(x["a"])
    expected = [ref_exact(phi, x, k, length) for k in range(length)]
    np.testing.assert_allclose(robustness_signal(phi, x), expected, rtol=0, atol=1e-9)


@SETTINGS
@given(formulas(weighted=True), signals())
def test_weighted_exact_matches_recursive_definition(phi, x):
    length = len(x["a"])
    expected = [ref_exact(phi, x, k, length, weighted=True) for k in range(length)]
    np.testing.assert_allclose(weighted_robustness_signal(phi, x), expected, rtol=0, atol=1e-9)


@SETTINGS
@given(formulas(), signals(), st.sampled_from([0.5, 3.0, 10.0]), st.booleans())
def test_smooth_matches_recursive_definition(phi, x, lam, stable):
    length = len(x["a"])
    expected = [ref_smooth(phi, x, k, length, lam) for k in range(length)]
    got = smooth_robustness_signal(phi, x, lam, stable_windows=stable)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


@SETTINGS
@given(formulas(negation=False), signals(), st.sampled_from([0.5, 3.0, 10.0, 100.0]))
def test_smooth_never_exceeds_exact_without_negation(phi, x, lam):
    """Soundness (§4.3): soft-min <= min and soft-max <= max at every node."""
    exact = robustness_signal(phi, x)
    for stable in (False, True):
        smooth = smooth_robustness_signal(phi, x, lam, stable_windows=stable)
        assert np.all(smooth <= exact + 1e-9)


@settings(max_examples=15, deadline=None)
@given(formulas(weighted=True), signals(), st.booleans(), st.booleans())
def test_numpy_and_casadi_smooth_agree(phi, x, weighted, stable):
    length = len(x["a"])
    syms = {v: ca.SX.sym(v, length, 3) for v in VEHICLES}
    expr = SmoothEvaluator(syms, 5.0, weighted, stable_windows=stable).values(phi, 0, length - 1)
    fn = ca.Function("rho", [syms["a"], syms["b"]], [expr])
    got = np.asarray(fn(x["a"], x["b"])).reshape(-1)
    want = SmoothEvaluator(x, 5.0, weighted, stable_windows=stable).values(phi, 0, length - 1)
    np.testing.assert_allclose(got, np.asarray(want).reshape(-1), rtol=1e-10, atol=1e-10)


def test_reference_is_not_vacuous():
    """The references disagree with a deliberately wrong window (guards the property tests)."""
    x = {"a": np.array([[3.0, 0, 0], [1, 0, 0], [4, 0, 0]]), "b": np.zeros((3, 3))}
    phi = Always(HalfSpace("a", (1, 0, 0)), Interval(0, 1))
    assert ref_exact(phi, x, 0, 3) == 1.0
    assert ref_exact(phi, x, 2, 3) == 4.0
    assert ref_smooth(phi, x, 0, 3, 10.0) == pytest.approx(1.0 - math.log1p(math.exp(-20)) / 10)


@SETTINGS
@given(formulas(), signals(), st.integers(0, 13))
def test_binding_sample_carries_the_robustness(phi, x, t):
    """ρ_φ(t) = ±μ_p(t_step) for the witness (sign = parity of the negations on its path)."""
    from planning.stl import binding_sample

    t = min(t, len(x["a"]) - 1)
    w = binding_sample(phi, x, t)
    rho = robustness_signal(phi, x)[t]
    assert abs(rho) == pytest.approx(abs(w.value), abs=1e-12)
    assert 0 <= w.step < len(x["a"])
    assert robustness_signal(w.predicate, x)[w.step] == pytest.approx(w.value, abs=1e-12)


# ---- λ per level --------------------------------------------------------------------------

LEVEL_LAMBDAS = st.sampled_from([0.5, 3.0, 10.0, 40.0, 100.0])
smoothings = st.builds(Smoothing, LEVEL_LAMBDAS, LEVEL_LAMBDAS, LEVEL_LAMBDAS, LEVEL_LAMBDAS)


def _top_nodes(f: Formula) -> set[int]:
    out: set[int] = set()
    stack = [f]
    while stack:
        node = stack.pop()
        if isinstance(node, And):
            out.add(id(node))
            stack.extend(node.args)
    return out


def ref_smooth_levels(f: Formula, x, k: int, length: int, sm: Smoothing,
                      top: set[int] | None = None) -> float:
    """Plain recursion of §4.3 with the λ of each level (planning.stl.smooth.Smoothing)."""
    top = _top_nodes(f) if top is None else top
    r = lambda g, t: ref_smooth_levels(g, x, t, length, sm, top)  # noqa: E731
    lam_t = sm.temporal
    if isinstance(f, MinDistance):
        return ref_smooth(f, x, k, length, sm.predicate)
    if isinstance(f, InBox | OutsideBox | PlaneBand | HalfSpace):
        return ref_smooth(f, x, k, length, sm.predicate)
    if isinstance(f, Not):
        return -r(f.child, k)
    if isinstance(f, Implies):
        return softmax([-r(f.left, k), r(f.right, k)], sm.boolean)
    if isinstance(f, And | Or):
        if id(f) in top:
            lam = sm.top
        elif all(isinstance(a, InBox | OutsideBox | PlaneBand | HalfSpace | MinDistance)
                 for a in f.args):
            lam = sm.predicate
        else:
            lam = sm.boolean
        vals = [r(a, k) for a in f.args]
        return softmin(vals, lam) if isinstance(f, And) else softmax(vals, lam)
    if isinstance(f, Always):
        return softmin([r(f.child, j) for j in _window(k, f.interval, length)], lam_t)
    if isinstance(f, Eventually):
        return softmax([r(f.child, j) for j in _window(k, f.interval, length)], lam_t)
    if isinstance(f, Next):
        return r(f.child, min(k + f.steps, length - 1))
    if isinstance(f, Until):
        return softmax(
            [softmin([r(f.right, j), softmin([r(f.left, i) for i in range(k, j + 1)], lam_t)],
                     lam_t)
             for j in _window(k, f.interval, length)],
            lam_t,
        )
    raise TypeError(f)


@SETTINGS
@given(formulas(), signals(), smoothings, st.booleans())
def test_smooth_with_levels_matches_recursive_definition(phi, x, sm, stable):
    """Each level's soft-min / soft-max with its own λ, flattening only where λ agree."""
    length = len(x["a"])
    expected = [ref_smooth_levels(phi, x, k, length, sm) for k in range(length)]
    got = smooth_robustness_signal(phi, x, sm, stable_windows=True)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    if not stable and max(sm.as_dict().values()) <= 10.0:  # shared sums: same function
        got = smooth_robustness_signal(phi, x, sm, stable_windows=False)
        np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-7)


@SETTINGS
@given(formulas(negation=False), signals(), smoothings)
def test_smooth_with_any_levels_never_exceeds_exact(phi, x, sm):
    """Soundness per operator, whatever λ each level has: ρ̃ <= ρ at every t_k."""
    exact = robustness_signal(phi, x)
    for stable in (False, True):
        smooth = smooth_robustness_signal(phi, x, sm, stable_windows=stable)
        assert np.all(smooth <= exact + 1e-9)


@settings(max_examples=15, deadline=None)
@given(formulas(), signals(), smoothings, st.booleans())
def test_casadi_mx_with_levels_matches_numpy(phi, x, sm, stable):
    """The optimiser's MX graph computes the same function as the numpy evaluator."""
    length = len(x["a"])
    syms = {v: ca.MX.sym(v, length, 3) for v in VEHICLES}
    ev = SmoothEvaluator(syms, sm, stable_windows=stable)
    expr = ev.evaluate(phi, 0, length - 1)
    fn = ca.Function("rho", [syms["a"], syms["b"]], [expr])
    got = np.asarray(fn(x["a"], x["b"])).reshape(-1)
    want = SmoothEvaluator(x, sm, stable_windows=stable).evaluate(phi, 0, length - 1)
    np.testing.assert_allclose(got, np.asarray(want).reshape(-1), rtol=1e-9, atol=1e-9)


def test_uniform_levels_are_the_single_lambda_semantics():
    rng = np.random.default_rng(11)
    x = {v: rng.uniform(-3, 3, (30, 3)) for v in VEHICLES}
    box = InBox("a", (-1, -1, -1), (1, 1, 1))
    phi = And((box.always(0, 4).eventually(0, 20), MinDistance("a", "b", 0.5).always(0, 29),
               OutsideBox("b", (0, 0, 0), (1, 1, 1)).always(0, 29)))
    for lam in (0.5, 10.0, 40.0):
        np.testing.assert_allclose(smooth_robustness_signal(phi, x, Smoothing.uniform(lam)),
                                   smooth_robustness_signal(phi, x, lam), rtol=0, atol=0)


def test_a_larger_level_lambda_brings_that_level_closer_to_exact():
    """Asymptotic completeness per level: a hovering drone (a plateau of n equal samples) is
    log(n)/λ_temporal below the exact □ — raising λ_temporal alone closes that gap."""
    x = {"a": np.zeros((41, 3)), "b": np.full((41, 3), 5.0)}
    phi = InBox("a", (-1, -1, -1), (1, 1, 1)).always(0, 40)
    exact = robustness_signal(phi, x)[0]
    gaps = [exact - smooth_robustness_signal(phi, x, Smoothing(10, 10, lt, 10))[0]
            for lt in (10.0, 40.0, 200.0)]
    assert gaps[0] > gaps[1] > gaps[2] > 0
