"""Motion primitives against closed forms; limits are never exceeded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.mission import Limits
from planning.primitives import (
    axis_with_duration,
    flight_time,
    min_time_axis,
    plan_motion,
    rest_to_rest_time,
)


def test_trapezoid_closed_form():
    prof = min_time_axis(0.0, 3.0, -1.0, 1.0, -1.0, 1.0)
    # D = 3 >= v²/a = 1: accelerate 1 s, cruise 2 s, brake 1 s
    assert prof.duration == pytest.approx(4.0)
    assert prof.durations == pytest.approx((1.0, 2.0, 1.0))
    assert prof.end == pytest.approx((3.0, 0.0))


def test_triangle_closed_form():
    prof = min_time_axis(0.0, 0.5, -1.0, 1.0, -1.0, 1.0)
    assert prof.duration == pytest.approx(2 * math.sqrt(0.5))
    assert prof.end == pytest.approx((0.5, 0.0))


def test_asymmetric_limits_closed_form():
    # up 2 m/s² to at most 1.5 m/s, brake at 0.5 m/s²: c = (1/2 + 1/0.5)/2 = 1.25
    prof = min_time_axis(0.0, 5.0, -1.0, 1.5, -0.5, 2.0)
    assert prof.duration == pytest.approx(5.0 / 1.5 + 1.5 * 1.25)
    assert rest_to_rest_time(5.0, 1.5, 2.0, 0.5) == pytest.approx(prof.duration)
    # backwards uses the negative bounds: v̲ = −1, accelerate with a̲ = −0.5, brake with ā = 2
    back = min_time_axis(5.0, 0.0, -1.0, 1.5, -0.5, 2.0)
    assert back.duration == pytest.approx(5.0 / 1.0 + 1.0 * 1.25)
    assert back.end == pytest.approx((0.0, 0.0))


def test_nonzero_boundary_velocity():
    prof = min_time_axis(0.0, 2.0, -1.0, 1.0, -1.0, 1.0, v0=1.0, v1=-1.0)
    assert prof.end == pytest.approx((2.0, -1.0))
    assert prof.duration == pytest.approx(4.0)


def test_stretched_axis_takes_the_given_time():
    prof = axis_with_duration(0.0, 1.0, 5.0, -1.0, 1.0, -1.0, 1.0)
    assert prof.duration == pytest.approx(5.0)
    assert prof.end == pytest.approx((1.0, 0.0), abs=1e-9)


LIMITS = Limits.model_validate({"velocity": [1.0, 0.7, 1.0], "acceleration": [1.0, 0.7, 1.0]})


@pytest.mark.parametrize("goal", [(3.0, 1.0, -0.5), (-0.2, 2.5, 0.1), (0.0, 0.0, 4.0)])
def test_synchronised_primitive_within_limits(goal):
    prim = plan_motion((0.0, 0.0, 1.0), np.add(goal, (0, 0, 1.0)), LIMITS)
    assert prim.duration == pytest.approx(flight_time((0, 0, 1.0), np.add(goal, (0, 0, 1)),
                                                      LIMITS))
    assert all(ax.duration == pytest.approx(prim.duration) for ax in prim.axes)
    t = np.linspace(0.0, prim.duration, 400)
    p, v, a = prim.sample(t)
    assert p[-1] == pytest.approx(np.add(goal, (0, 0, 1.0)))
    assert v[-1] == pytest.approx(np.zeros(3), abs=1e-9)
    assert np.all(v <= LIMITS.velocity.hi + 1e-9) and np.all(v >= LIMITS.velocity.lo - 1e-9)
    assert np.all(a <= LIMITS.acceleration.hi + 1e-9)
    assert np.all(a >= LIMITS.acceleration.lo - 1e-9)
    # numerically consistent: v is the integral of a, p of v
    dt = t[1] - t[0]
    assert np.allclose(np.cumsum(v[:-1] * dt, axis=0)[-1], p[-1] - p[0], atol=5e-3)
