"""The velocity-estimate feed-forward's estimator (vehicles.velocity_bias): b̂ = v̂ − dp̂/dt
over a window of the vehicle's own samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicles.velocity_bias import VelocityBiasEstimator


def _feed(est: VelocityBiasEstimator, t: np.ndarray, p: np.ndarray, v: np.ndarray):
    for ti, pi, vi in zip(t, p, v, strict=True):
        out = est.update(float(ti), float(pi[0]), float(pi[1]), float(vi[0]), float(vi[1]))
    return out


def _circle(t: np.ndarray, r: float = 2.0, w: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    p = np.column_stack([r * np.cos(w * t), r * np.sin(w * t)])
    v = np.column_stack([-r * w * np.sin(w * t), r * w * np.cos(w * t)])
    return p, v


def test_a_consistent_estimate_has_no_bias_even_while_turning():
    t = np.arange(0.0, 3.0, 0.05)
    p, v = _circle(t)
    bn, be = _feed(VelocityBiasEstimator(), t, p, v)
    assert math.hypot(bn, be) < 0.01


def test_a_velocity_estimate_off_its_position_is_measured():
    """PX4 SIH at hover: the position still, the velocity estimate 0.35 m/s east."""
    t = np.arange(0.0, 2.0, 0.05)
    p = np.zeros((len(t), 2))
    v = np.tile([0.05, -0.35], (len(t), 1))
    est = VelocityBiasEstimator()
    bn, be = _feed(est, t, p, v)
    assert bn == pytest.approx(0.05, abs=1e-9) and be == pytest.approx(-0.35, abs=1e-9)
    hover = np.array([1.0, 2.0, -3.0, 0.1, 0.0, 0.05, 0.2, 0.1, 0.0, 0.5, 0.1])
    out = est.apply_row(hover)
    assert np.allclose(out[3:5], hover[3:5] + [0.05, -0.35])
    assert np.array_equal(out[5:], hover[5:]) and np.array_equal(out[:3], hover[:3])
    assert est.estimate().span == pytest.approx(1.0, abs=0.06)


def test_the_feed_forward_acts_wherever_the_plan_is_not_turning_fast():
    """Full at hover and in straight flight (PX4 SIH's estimate is off in motion too), none in
    a fast turn, linear between; with a speed band it also fades with the plan's speed."""
    t = np.arange(0.0, 2.0, 0.05)
    est = VelocityBiasEstimator()
    _feed(est, t, np.zeros((len(t), 2)), np.tile([0.4, 0.0], (len(t), 1)))
    row = np.zeros(11)
    assert est.weight(row) == 1.0
    for v in (0.2, 0.5, 1.0, 3.0):
        row[3:5] = [0.6 * v, 0.8 * v]
        assert est.weight(row) == 1.0, v
        assert est.apply_row(row)[3] == pytest.approx(0.6 * v + 0.4)
    for rate, w in ((-0.1, 1.0), (0.35, 0.5), (-1.05, 0.0)):
        row[10] = rate
        assert est.weight(row) == pytest.approx(w), rate
    banded = VelocityBiasEstimator(speed_on=0.2, speed_off=0.5)
    _feed(banded, t, np.zeros((len(t), 2)), np.tile([0.4, 0.0], (len(t), 1)))
    row = np.zeros(11)
    for v, w in ((0.2, 1.0), (0.35, 0.5), (0.5, 0.0), (1.0, 0.0)):
        row[3:5] = [0.6 * v, 0.8 * v]
        assert banded.weight(row) == pytest.approx(w), v
        assert banded.apply_row(row)[3] == pytest.approx(0.6 * v + w * 0.4)
    row[3:5] = 0.0
    for rate, w in ((-0.1, 1.0), (0.35, 0.5), (-1.05, 0.0)):
        row[10] = rate
        assert banded.weight(row) == pytest.approx(w), rate
    assert banded.weight(np.zeros(10)) == 1.0  # a row without ψ̇: the speed alone


@settings(max_examples=50, deadline=None)
@given(bias=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6)),
       w=st.floats(0.1, 1.5), rate=st.sampled_from([10.0, 20.0, 50.0]))
def test_the_bias_of_a_moving_vehicle_is_found(bias, w, rate):
    t = np.arange(0.0, 2.5, 1.0 / rate)
    p, v = _circle(t, w=w)
    bn, be = _feed(VelocityBiasEstimator(max_bias=1.0), t, p, v + np.asarray(bias))
    assert bn == pytest.approx(bias[0], abs=0.02) and be == pytest.approx(bias[1], abs=0.02)


def test_nothing_until_the_window_spans_min_span_and_the_norm_is_clipped():
    est = VelocityBiasEstimator(min_span=0.5, max_bias=0.3)
    t = np.arange(0.0, 0.45, 0.05)
    assert _feed(est, t, np.zeros((len(t), 2)), np.tile([0.0, 2.0], (len(t), 1))) == (0.0, 0.0)
    t = np.arange(0.45, 1.5, 0.05)
    bn, be = _feed(est, t, np.zeros((len(t), 2)), np.tile([0.0, 2.0], (len(t), 1)))
    assert bn == pytest.approx(0.0) and be == pytest.approx(0.3)


def test_an_estimator_reset_a_gap_or_a_reboot_starts_the_window_again():
    est = VelocityBiasEstimator()
    t = np.arange(0.0, 1.5, 0.05)
    _feed(est, t, np.zeros((len(t), 2)), np.tile([0.3, 0.0], (len(t), 1)))
    assert est.estimate().north == pytest.approx(0.3)
    # the position estimate jumps 1 m (an EKF reset): not a velocity
    assert est.update(1.5, 1.0, 0.0, 0.3, 0.0) == (0.0, 0.0)
    assert est.estimate().resets == 1
    t = np.arange(1.55, 2.6, 0.05)
    _feed(est, t, np.tile([1.0, 0.0], (len(t), 1)), np.tile([0.3, 0.0], (len(t), 1)))
    assert est.estimate().north == pytest.approx(0.3)
    assert est.update(3.5, 1.0, 0.0, 0.3, 0.0) == (0.0, 0.0)  # a 0.9 s gap
    est.update(3.55, 1.0, 0.0, 0.3, 0.0)
    assert est.update(0.1, 0.0, 0.0, 0.0, 0.0) == (0.0, 0.0)  # the vehicle rebooted
    assert est.estimate().resets == 2
    assert est.update(0.15, math.nan, 0.0, 0.0, 0.0) == (0.0, 0.0)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="window"):
        VelocityBiasEstimator(window=0.0)
    with pytest.raises(ValueError, match="min_span"):
        VelocityBiasEstimator(window=0.5, min_span=1.0)
    with pytest.raises(ValueError, match="speed_on < speed_off"):
        VelocityBiasEstimator(speed_on=0.5, speed_off=0.5)
    with pytest.raises(ValueError, match="both speed_on and speed_off"):
        VelocityBiasEstimator(speed_on=0.5)
