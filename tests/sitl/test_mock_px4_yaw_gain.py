"""The PX4 mock's yaw-rate setpoint is PX4's: ``AttitudeControl::setProportionalGain`` divides
the yaw gain by MC_YAW_WEIGHT, which ``update`` applies to the heading error, so the rate
setpoint is (MC_YAW_P / w)·2·sin(w·Δ/2) + feed-forward ≈ MC_YAW_P·Δ (real PX4 SIH ULogs:
rate_sp / Δ = 2.77–2.81 with MC_YAW_P 2.8); the mock had MC_YAW_P·MC_YAW_WEIGHT = 1.12."""

from __future__ import annotations

import math

import pytest

from sitl_mock.controller import PositionController, Setpoint, yaw_rate_setpoint
from sitl_mock.params import ParamTable, px4_specs
from sitl_mock.physics import QuadState


def _controller() -> PositionController:
    ctrl = PositionController()
    ctrl.apply_px4_params(ParamTable(px4_specs(1), bytewise=True).__getitem__)
    return ctrl


def test_the_yaw_gain_is_mc_yaw_p_with_the_weight_compensated():
    ctrl = _controller()
    assert ctrl.params.yaw_gain == pytest.approx(2.8) and ctrl.params.yaw_weight == 0.4
    s = QuadState(z=-2.0, yaw=0.0)
    s.on_ground = False
    for deg in (2.0, 5.0, 10.0):
        sp = Setpoint(x=0.0, y=0.0, z=-2.0, yaw=math.radians(deg))
        rate = ctrl.update(sp, s, 0.004).yaw_rate
        assert rate / math.radians(deg) == pytest.approx(2.8, rel=0.01)


def test_large_errors_follow_the_scaled_quaternion_error_and_the_feed_forward_adds():
    # Δ = 180°: (2.8 / 0.4)·2·sin(0.4·π/2) = 8.23 rad/s, not 2.8·π = 8.80
    assert yaw_rate_setpoint(math.pi, 0.0, 2.8, 0.4) == pytest.approx(
        14.0 * math.sin(0.2 * math.pi))
    assert yaw_rate_setpoint(0.1, 0.5, 2.8, 0.4) == pytest.approx(
        2.8 / 0.4 * 2 * math.sin(0.02) + 0.5)
    # weight 0: PX4 leaves the heading alone, only the feed-forward turns the vehicle
    assert yaw_rate_setpoint(0.5, 0.3, 2.8, 0.0) == 0.3


def test_the_rate_limit_still_bounds_it():
    ctrl = _controller()
    ctrl.params.yaw_rate_max = math.radians(30.0)
    s = QuadState(z=-2.0, yaw=0.0)
    s.on_ground = False
    rate = ctrl.update(Setpoint(x=0.0, y=0.0, z=-2.0, yaw=math.radians(90.0)), s, 0.004).yaw_rate
    assert rate == pytest.approx(math.radians(30.0))
