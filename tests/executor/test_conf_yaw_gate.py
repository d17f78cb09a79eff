"""The yaw gate against what ArduCopter GUIDED really applies (AC_AttitudeControl
``input_thrust_vector_heading_rad``): the heading rate is clamped to
min(ATC_SLEW_YAW / 100, ATC_RATE_Y_MAX if > 0) deg/s and shaped with ATC_ACCEL_Y_MAX; a plan
above either is refused naming the parameter and the plan's figure."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from executor.flight.plan_gate import check_vehicle_limits, plan_yaw_accelerations
from planning.trajectory import VehicleTrajectory
from vehicles.autopilots import PX4, ArduPilot

AP_PARAMS = {"WPNAV_SPEED": 500, "WPNAV_SPEED_UP": 250, "WPNAV_SPEED_DN": 150,
             "WPNAV_ACCEL": 250, "WPNAV_ACCEL_Z": 100, "GUID_TIMEOUT": 3,
             "ATC_RATE_Y_MAX": 0.0, "ATC_ACCEL_Y_MAX": 27000.0, "ATC_SLEW_YAW": 6000.0}
PX4_PARAMS = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
              "MPC_ACC_HOR_MAX": 5.0, "MPC_ACC_UP_MAX": 4.0, "MPC_ACC_DOWN_MAX": 3.0,
              "COM_OF_LOSS_T": 1.0, "MC_YAWRATE_MAX": 200.0, "MPC_YAWRAUTO_MAX": 60.0}
TS = 0.05


def _hover_plan(yaw: np.ndarray) -> SimpleNamespace:
    """One vehicle hovering at 2 m, its heading ``yaw`` (rad) sampled every TS (the gate reads
    only a plan's trajectories)."""
    n = len(yaw)
    t = np.arange(n) * TS
    p = np.tile([0.0, 0.0, 2.0], (n, 1))
    traj = VehicleTrajectory("uav1", t, p, np.zeros((n, 3)), np.zeros((n, 3)), yaw)
    return SimpleNamespace(trajectories={"uav1": traj})


def _ramp(rate_deg: float, accel_deg: float, seconds: float = 6.0) -> np.ndarray:
    """A heading that accelerates at ``accel_deg`` °/s² to ``rate_deg`` °/s and turns on."""
    t = np.arange(int(seconds / TS)) * TS
    t_up = rate_deg / accel_deg
    psi = np.where(t < t_up, 0.5 * accel_deg * t**2,
                   0.5 * accel_deg * t_up**2 + rate_deg * (t - t_up))
    return np.radians(psi)


def _lines(plan: SimpleNamespace, params: dict[str, float]) -> list[str]:
    lim = ArduPilot().limits_from_parameters(params)
    return [str(p) for p in check_vehicle_limits(plan, {"uav1": lim})]


@pytest.mark.parametrize("params, name, bound", [
    ({}, "ATC_SLEW_YAW", 60.0),                               # ATC_RATE_Y_MAX 0: the slew
    ({"ATC_RATE_Y_MAX": 45.0}, "ATC_RATE_Y_MAX", 45.0),        # the smaller binds
    ({"ATC_RATE_Y_MAX": 90.0}, "ATC_SLEW_YAW", 60.0),
    ({"ATC_SLEW_YAW": 3000.0, "ATC_RATE_Y_MAX": 45.0}, "ATC_SLEW_YAW", 30.0)])
def test_the_ardupilot_yaw_rate_bound_is_the_smaller_of_slew_and_rate_max(params, name, bound):
    lim = ArduPilot().limits_from_parameters({**AP_PARAMS, **params})
    assert math.degrees(lim.yaw_rate) == pytest.approx(bound)
    assert lim.source_of("yaw_rate") == name
    assert lim.describe("yaw_rate").startswith(f"{name} = ")


def test_a_plan_above_atc_slew_yaw_is_refused_and_one_within_passes():
    fast = _hover_plan(_ramp(75.0, 100.0))
    (line,) = _lines(fast, AP_PARAMS)
    assert line.startswith("uav1: ATC_SLEW_YAW = 6000 (60.00 °/s): the plan's yaw rate is "
                           "75.00 °/s at t="), line
    assert not _lines(_hover_plan(_ramp(55.0, 60.0)), AP_PARAMS)
    # a larger slew lets the same plan through
    assert not _lines(fast, {**AP_PARAMS, "ATC_SLEW_YAW": 9000.0})


def test_a_yaw_acceleration_above_atc_accel_y_max_is_refused_naming_it():
    jerky = _hover_plan(_ramp(50.0, 400.0))
    assert np.degrees(np.abs(plan_yaw_accelerations(jerky.trajectories["uav1"]))).max() > 270.0
    (line,) = _lines(jerky, AP_PARAMS)
    assert line.startswith("uav1: ATC_ACCEL_Y_MAX = 27000 (270.00 °/s²): the plan's yaw "
                           "acceleration is "), line
    # ATC_ACCEL_Y_MAX 0 disables the shaping: no bound
    assert not _lines(jerky, {**AP_PARAMS, "ATC_ACCEL_Y_MAX": 0.0})
    # PX4 reads no yaw-acceleration bound: only MC_YAWRATE_MAX
    px4 = PX4().limits_from_parameters(PX4_PARAMS)
    assert not check_vehicle_limits(jerky, {"uav1": px4})


def test_the_default_heading_limits_pass_stock_arducopter():
    """The mission's default heading bounds (60°/s, 60°/s²) against stock ArduCopter
    (ATC_SLEW_YAW 6000, ATC_ACCEL_Y_MAX 27000): within both, at the edge of the slew."""
    from planning.mission.models import DEFAULT_YAW_ACCELERATION, DEFAULT_YAW_RATE
    plan = _hover_plan(_ramp(math.degrees(DEFAULT_YAW_RATE),
                             math.degrees(DEFAULT_YAW_ACCELERATION)))
    assert not _lines(plan, AP_PARAMS)
