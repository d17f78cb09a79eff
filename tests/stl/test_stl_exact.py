"""Exact robustness (paper §4.2): hand-computed values for each operator on short signals."""

from __future__ import annotations

import numpy as np
import pytest

from planning.stl import (
    Always,
    Eventually,
    HalfSpace,
    InBox,
    Interval,
    MinDistance,
    OutsideBox,
    PlaneBand,
    binding_sample,
    robustness,
    robustness_signal,
)


def along_x(values) -> np.ndarray:
    """Positions (K, 3) moving along x only."""
    p = np.zeros((len(values), 3))
    p[:, 0] = values
    return p


X = HalfSpace("a", (1, 0, 0))  # μ = x
Y = HalfSpace("a", (0, 1, 0))  # μ = y
SEQ = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0]


def test_in_box_is_min_distance_to_faces():
    p = {"a": np.array([[0.5, 0.2, -0.1], [0.5, 0.5, 0.5]])}
    box = InBox("a", (0, 0, 0), (1, 1, 1))
    np.testing.assert_allclose(robustness_signal(box, p), [-0.1, 0.5])


def test_outside_box_is_max_outward_distance():
    p = {"a": np.array([[2.0, 0.5, 0.5], [0.5, 0.4, 0.5], [-1.0, 3.0, 0.5]])}
    box = OutsideBox("a", (0, 0, 0), (1, 1, 1))
    # outside by 1 along +x; inside, 0.4 from the nearest face (y = 0); diagonal: max gap 2
    np.testing.assert_allclose(robustness_signal(box, p), [1.0, -0.4, 2.0])


def test_min_distance():
    p = {"a": np.zeros((2, 3)), "b": np.array([[3.0, 4.0, 0.0], [0.3, 0.4, 0.0]])}
    np.testing.assert_allclose(robustness_signal(MinDistance("a", "b", 1.0), p), [4.0, -0.5])


def test_plane_band_uses_unit_normal():
    band = PlaneBand("a", (1.0, 0, 0), (2.0, 0, 0), 1.0, 3.0)  # dist = x − 1 ∈ (1, 3)
    np.testing.assert_allclose(robustness_signal(band, {"a": along_x([3.5, 1.5, 5.0])}),
                               [0.5, -0.5, -1.0])


def test_not_and_or_implies():
    p = {"a": np.array([[1.0, 4.0, 0], [-2.0, 0.5, 0], [3.0, -1.0, 0]])}
    np.testing.assert_allclose(robustness_signal(~X, p), [-1.0, 2.0, -3.0])
    np.testing.assert_allclose(robustness_signal(X & Y, p), [1.0, -2.0, -1.0])
    np.testing.assert_allclose(robustness_signal(X | Y, p), [4.0, 0.5, 3.0])
    np.testing.assert_allclose(robustness_signal(X.implies(Y), p), [4.0, 2.0, -1.0])


def test_always_with_clipping_at_the_end():
    p = {"a": along_x(SEQ)}
    # k + [1, 2]; k = 6: window [7, 7]; k = 7: starts past the end -> the last sample alone
    np.testing.assert_allclose(robustness_signal(X.always(1, 2), p), [1, 1, 1, 5, 2, 2, 6, 6])


def test_eventually_and_next():
    p = {"a": along_x(SEQ)}
    np.testing.assert_allclose(robustness_signal(X.eventually(0, 2), p), [4, 4, 5, 9, 9, 9, 6, 6])
    np.testing.assert_allclose(robustness_signal(X.next(1), p), [1, 4, 1, 5, 9, 2, 6, 6])
    np.testing.assert_allclose(robustness_signal(X.next(3), p), [1, 5, 9, 2, 6, 6, 6, 6])


def test_until():
    p = {"a": np.array([[2.0, -1, 0], [1.0, -2, 0], [3.0, 4, 0], [0.5, 5, 0]])}
    # k=0: k'=1: min(-2, 1) ; k'=2: min(4, min(2,1,3)) = 1 ; k'=3: min(5, 0.5) -> max = 1
    np.testing.assert_allclose(robustness_signal(X.until(Y, 1, 3), p), [1.0, 1.0, 0.5, 0.5])


def test_nested_eventually_always():
    p = {"a": along_x(SEQ)}
    # □[0,1]: [1,1,1,1,5,2,2,6] ; ◇[0,3] of it at k=0: 1 ; k=2: max(1,1,5,2) = 5
    sig = robustness_signal(X.always(0, 1).eventually(0, 3), p)
    np.testing.assert_allclose(sig, [1, 5, 5, 5, 6, 6, 6, 6])


def test_robustness_at_step_matches_signal():
    p = {"a": along_x(SEQ), "b": along_x(SEQ[::-1]) + 0.5}
    phi = (X.always(0, 2) | MinDistance("a", "b", 1.0).eventually(1, 3)).always(0, 4)
    sig = robustness_signal(phi, p)
    assert [robustness(phi, p, k) for k in range(len(SEQ))] == pytest.approx(list(sig))


def test_binding_sample_points_at_the_worst_time():
    p = {"a": along_x(SEQ)}
    w = binding_sample(X.always(0, 7), p)
    assert (w.step, w.value) == (1, 1.0)
    w = binding_sample(X.eventually(2, 7), p)
    assert (w.step, w.value) == (5, 9.0)
    w = binding_sample((X.always(0, 1)).eventually(0, 7), p)
    assert (w.step, w.value) == (7, 6.0)  # □[0,1] at k = 7 is the last sample alone


def test_interval_from_seconds():
    assert Interval.from_seconds(0.0, 1.0, 0.05) == Interval(0, 20)
    with pytest.raises(ValueError):
        Interval(3, 2)


def test_bad_signals_are_rejected():
    with pytest.raises(ValueError, match="different lengths"):
        robustness(MinDistance("a", "b", 1.0), {"a": np.zeros((3, 3)), "b": np.zeros((4, 3))})
    with pytest.raises(KeyError, match="b"):
        robustness(MinDistance("a", "b", 1.0), {"a": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="K x 3"):
        robustness(X, {"a": np.zeros((3, 2))})
    with pytest.raises(ValueError, match="outside the signal"):
        robustness(X, {"a": np.zeros((3, 3))}, t=3)


def test_always_accepts_interval_object():
    p = {"a": along_x(SEQ)}
    assert robustness(Always(X, Interval(2, 4)), p) == 1.0
    assert robustness(Eventually(X, Interval(2, 4)), p) == 5.0


def test_binding_sample_of_until_next_and_negation():
    p = {"a": np.array([[2.0, -1, 0], [1.0, -2, 0], [3.0, 4, 0], [0.5, 5, 0]])}
    w = binding_sample(X.until(Y, 1, 3), p)  # k' = 2: min(y=4, min x over [0, 2] = 1 at k=1)
    assert (w.predicate, w.step, w.value) == (X, 1, 1.0)
    w = binding_sample(~Y.next(2), p)
    assert (w.predicate, w.step, w.value) == (Y, 2, 4.0)
