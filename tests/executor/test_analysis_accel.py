"""Flown acceleration in the limits table: a filter matched to the vehicles' bandwidth, a
tolerance from its measured noise; estimate noise is not a violation, a real excess is."""

from __future__ import annotations

import numpy as np
import pytest

from executor.analysis.metrics import (
    ACCEL_METHOD,
    acceleration_from_velocity,
    acceleration_noise,
    limit_use,
)
from planning.mission import load_mission
from planning.trajectory import VehicleTrajectory

TS = 0.05


@pytest.fixture(scope="module")
def mission():
    return load_mission("scenarios/wind_turbine.yaml")


def _track(t: np.ndarray, v: np.ndarray) -> VehicleTrajectory:
    p = np.cumsum(v, axis=0) * TS + [0.0, 0.0, 5.0]
    return VehicleTrajectory("uav1", t, p, v, acceleration_from_velocity(t, v), np.zeros(len(t)))


def _noisy_hover(seed: int = 3, n: int = 400, sigma: float = 0.05) -> np.ndarray:
    """A hover's estimated velocity: white noise (σ 0.05 m/s at 20 Hz) plus a slow wander."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * TS
    wander = 0.1 * np.column_stack([np.sin(0.7 * t), np.cos(0.5 * t), 0.3 * np.sin(0.9 * t)])
    return wander + rng.normal(0.0, sigma, (n, 3))


def test_estimate_noise_in_hover_is_not_an_acceleration_violation(mission) -> None:
    t = np.arange(400) * TS
    v = _noisy_hover()
    # the two-sample difference over 0.15 s makes spikes beyond the 0.7 m/s² bound of y
    crude = np.diff(v, axis=0) / TS
    assert np.max(np.abs(crude)) > 2.0
    (use,) = limit_use(mission, {"uav1": _track(t, v)}, flown=True)
    assert use.ok, (use.accel_min, use.accel_max, use.accel_tolerance)
    assert use.accel_method == ACCEL_METHOD and "Savitzky-Golay" in use.accel_method


def test_a_real_excess_is_still_flagged(mission) -> None:
    """2 m/s² for 1 s (as real PX4 flew against a 1 m/s² bound), with the same noise."""
    t = np.arange(400) * TS
    ramp = np.clip(t - 5.0, 0.0, 1.0) * 2.0 - np.clip(t - 12.0, 0.0, 1.0) * 2.0
    v = _noisy_hover()
    v[:, 0] += ramp
    (use,) = limit_use(mission, {"uav1": _track(t, v)}, flown=True)
    assert not use.ok
    assert use.accel_max[0] == pytest.approx(2.0, abs=0.3)
    assert use.accel_tolerance[0] < 0.6  # the noise term does not hide it


def test_noise_estimate_matches_the_filtered_spread() -> None:
    t = np.arange(2000) * TS
    rng = np.random.default_rng(0)
    v = rng.normal(0.0, 0.05, (2000, 3))
    a = acceleration_from_velocity(t, v)
    sigma = acceleration_noise(t, v)
    np.testing.assert_allclose(sigma, np.std(a[20:-20], axis=0), rtol=0.25)


def test_plans_keep_their_own_accelerations_and_no_noise_term(mission) -> None:
    t = np.arange(100) * TS
    v = np.tile([0.5, 0.0, 0.0], (100, 1))
    tr = VehicleTrajectory("uav1", t, np.cumsum(v, axis=0) * TS, v, np.zeros((100, 3)),
                           np.zeros(100))
    (use,) = limit_use(mission, {"uav1": tr})
    assert use.accel_method == "planned" and use.accel_tolerance == (1e-4,) * 3
