"""The heading profile respects the mission's yaw-rate and yaw-acceleration bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.heading import heading_rates, plan_heading, rate_limited, yaw_limits
from planning.mission import MissionError, mission_from_dict, mission_to_dict
from planning.mission.models import DEFAULT_YAW_ACCELERATION, DEFAULT_YAW_RATE


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("rate, accel, ts", [(math.radians(45), math.radians(270), 0.05),
                                             (math.radians(60), math.radians(20), 0.05),
                                             (1.0, None, 0.1), (0.3, 0.5, 0.02)])
def test_rate_and_acceleration_bounds_hold(seed, rate, accel, ts):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 400))
    desired = np.cumsum(rng.choice([0.0, 0.0, 0.0, 1.0], n) * rng.normal(0, 2.0, n))
    psi = rate_limited(np.angle(np.exp(1j * desired)), ts, rate, max_accel=accel)
    assert len(psi) == n
    step = np.diff(psi)
    assert np.all(np.abs(step) <= rate * ts * (1 + 1e-9))
    assert np.all(np.abs(heading_rates(np.arange(n) * ts, psi)) <= rate * (1 + 1e-9))
    if accel is not None:
        assert np.all(np.abs(np.diff(psi, 2)) <= accel * ts * ts * (1 + 1e-9))


def test_a_hold_is_reached_before_a_dwell():
    """The backward pass turns early: a heading asked from sample 100 on is met there."""
    ts = 0.05
    desired = np.zeros(200)
    desired[100:] = math.pi / 2
    held = np.arange(200) >= 100
    psi = rate_limited(desired, ts, math.radians(45), max_accel=math.radians(270), held=held)
    assert np.all(np.abs(psi[104:] - math.pi / 2) < 1e-9)  # W = 7: exact from 3 samples in
    assert abs(psi[100] - math.pi / 2) < math.radians(3)
    assert psi[60] > 0.0  # already turning


def test_the_missions_bounds_drive_plan_heading(turbine):
    rate, accel = yaw_limits(turbine)
    assert rate == pytest.approx(DEFAULT_YAW_RATE) and accel == pytest.approx(
        DEFAULT_YAW_ACCELERATION)
    data = mission_to_dict(turbine)
    data["vehicles"][1]["limits"]["yaw_rate"] = 0.2
    slow = mission_from_dict(data)
    assert yaw_limits(slow) == (0.2, pytest.approx(DEFAULT_YAW_ACCELERATION))
    assert yaw_limits(slow, "uav1")[0] == pytest.approx(DEFAULT_YAW_RATE)
    t = np.arange(0, 13.0001, turbine.ts)
    v = np.zeros((len(t), 3))
    v[:, 0] = np.cos(t)  # a drone swinging to and fro: the travel heading flips
    v[:, 1] = 0.5
    psi = plan_heading(slow, t, v, [], vehicle_id="uav2")
    assert np.abs(heading_rates(t, psi)).max() <= 0.2 + 1e-9
    fast = plan_heading(slow, t, v, [], vehicle_id="uav1")
    assert np.abs(heading_rates(t, fast)).max() > 0.2


@pytest.mark.parametrize("field, value, problem", [
    ("yaw_rate", 45, "45 rad/s is above the 6.2832 rad/s a yaw rate may have (360°/s): give "
                     "radians; 45°/s would be 0.7854 rad/s"),
    ("yaw_acceleration", 270, "give radians; 270°/s² would be 4.7124 rad/s²"),
    ("yaw_rate", 0, "greater than 0"),
])
def test_a_bad_yaw_bound_is_one_clear_line(turbine, field, value, problem):
    data = mission_to_dict(turbine)
    data["vehicles"][0]["limits"][field] = value
    with pytest.raises(MissionError) as err:
        mission_from_dict(data, "m.yaml")
    text = str(err.value)
    assert text.startswith(f"m.yaml: vehicles[0].limits.{field}: ") and "\n" not in text
    assert problem in text


def test_relaxed_yaw_limits_may_not_be_tighter(turbine):
    data = mission_to_dict(turbine)
    v = data["vehicles"][0]
    v["relaxed_limits"] = dict(v["limits"], yaw_rate=v["limits"]["yaw_rate"] / 2)
    with pytest.raises(MissionError, match=r"vehicles\[0\]\.relaxed_limits\.yaw_rate: .*tighter"):
        mission_from_dict(data, "m.yaml")
