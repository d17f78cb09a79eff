"""The height check tells an offset of the estimate's vertical origin (a narrow spread about a
median far from 0: PX4's origin altitude or barometer calibration taken from a GNSS height)
from an estimate wandering in flight (a wide spread)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from executor.analysis.estimator import heights_of


def _vehicle(z_est: np.ndarray, rng: np.ndarray, t: np.ndarray) -> SimpleNamespace:
    pos = np.column_stack([np.zeros_like(t), np.zeros_like(t), z_est])
    return SimpleNamespace(t=t, position=pos,
                           rangefinder=np.column_stack([t, t + 40.0, rng]))


def test_an_origin_offset_has_a_median_far_from_zero_and_a_narrow_spread():
    t = np.arange(0.0, 13.0, 0.1)
    true_h = 1.0 + 0.5 * np.sin(t)
    check, contacts = heights_of("uav2", _vehicle(true_h - 0.6, true_h, t), None, 0.0, 13.0)
    assert check is not None and contacts == []
    assert check.error_median == pytest.approx(-0.6, abs=1e-6)
    assert check.error_max - check.error_min == pytest.approx(0.0, abs=1e-6)


def test_a_wandering_estimate_has_a_wide_spread_about_its_median():
    t = np.arange(0.0, 13.0, 0.1)
    true_h = np.full_like(t, 1.0)
    wander = 0.8 * np.sin(2 * np.pi * t / 13.0)
    check, _ = heights_of("uav1", _vehicle(true_h + wander, true_h, t), None, 0.0, 13.0)
    assert check is not None
    assert abs(check.error_median) < 0.1 and check.error_max - check.error_min > 1.5
