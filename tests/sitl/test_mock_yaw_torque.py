"""The PX4 mock's yaw follows a planned heading as SIH does: a slow yaw-rate loop and a yaw
torque bound, so an aggressive heading profile (90°/s, 720°/s²) lags far behind while the
mission's default yaw limits are followed within a few degrees (measured on real PX4 SIH:
19° median for 90°/s and 720°/s², 3° for 30°/s and 80°/s²; the mock's model reproduces the
first within ~4°)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.heading import _desired, heading_rates, rate_limited, yaw_limits
from sitl_mock.config import DEFAULT_REALISM, default_quad
from sitl_mock.controller import PositionController, Setpoint
from sitl_mock.params import ParamTable, px4_specs
from sitl_mock.physics import Quadrotor, wrap_pi
from sitl_mock.px4 import sih_yaw_loop

DT = 1.0 / 250.0


def _px4_airframe(yaw_torque: bool = True) -> tuple[Quadrotor, PositionController]:
    table = ParamTable(px4_specs(1), bytewise=True)
    quad = Quadrotor(default_quad("px4"), DT)
    if yaw_torque:
        quad.set_yaw_loop(*sih_yaw_loop(table.__getitem__, quad.params.hover_thrust))
    ctrl = PositionController()
    ctrl.apply_px4_params(table.__getitem__)
    return quad, ctrl


def _fly_heading(t: np.ndarray, yaw_enu: np.ndarray, yaw_torque: bool = True) -> np.ndarray:
    """Hover at 2 m and stream the heading profile as the executor does (yaw and its central
    difference as feed-forward, NED: ψ_ned = π/2 − ψ_enu, r_ned = −r_enu, held for Ts);
    the heading error |ψ − ψ_plan| (degrees) at every physics step."""
    quad, ctrl = _px4_airframe(yaw_torque)
    s = quad.state
    s.z, s.on_ground, s.thrust = -2.0, False, quad.params.hover_thrust
    s.yaw = wrap_pi(math.pi / 2 - yaw_enu[0])
    rate = heading_rates(t, yaw_enu)
    errors = []
    for k in range(len(t) - 1):
        sp = Setpoint(x=0.0, y=0.0, z=-2.0, vx=0.0, vy=0.0, vz=0.0,
                      yaw=wrap_pi(math.pi / 2 - yaw_enu[k]), yaw_rate=-rate[k])
        for i in range(round((t[k + 1] - t[k]) / DT)):
            cmd = ctrl.update(sp, s, DT)
            quad.step(cmd.roll, cmd.pitch, cmd.yaw_rate, cmd.thrust)
            want = math.pi / 2 - (yaw_enu[k] + rate[k] * i * DT)
            errors.append(abs(wrap_pi(s.yaw - want)))
    return np.degrees(errors)


def _profiles(mission, plan, rate: float, accel: float) -> dict[str, np.ndarray]:
    out = {}
    for vid, traj in plan.trajectories.items():
        psi, held = _desired(mission, traj.t, traj.v, plan.assignment[vid], 0.0)
        psi, held = _desired(mission, traj.t, traj.v, plan.assignment[vid],
                             float(psi[np.argmax(held)]))  # as plan_heading starts
        out[vid] = rate_limited(psi, mission.ts, rate, max_accel=accel, held=held)
    return out


def test_the_yaw_torque_bound_is_sihs():
    table = ParamTable(px4_specs(1), bytewise=True)
    tau, accel = sih_yaw_loop(table.__getitem__, 0.5)
    assert tau == pytest.approx(0.03 * 6.5 * 0.05 / (0.2 * 0.1))  # 0.49 s
    assert accel == pytest.approx(4 * 0.1 * 0.5 / 0.03)  # 6.7 rad/s²
    assert "yaw_torque" in DEFAULT_REALISM["px4"] and "yaw_torque" not in DEFAULT_REALISM[
        "ardupilot"]


def test_an_aggressive_heading_lags_and_the_default_one_is_followed(turbine, turbine_plan):
    fast = _profiles(turbine, turbine_plan, math.radians(90), math.radians(720))
    rate, accel = yaw_limits(turbine)
    default = _profiles(turbine, turbine_plan, rate, accel)
    fast_err = {vid: _fly_heading(turbine_plan.trajectories[vid].t, y) for vid, y in fast.items()}
    assert max(np.median(e) for e in fast_err.values()) > 10.0
    assert max(e.max() for e in fast_err.values()) > 30.0
    for vid, yaw in default.items():
        err = _fly_heading(turbine_plan.trajectories[vid].t, yaw)
        assert np.median(err) <= 5.0 and err.max() <= 20.0, vid
    # without SIH's slow yaw the same aggressive profile is followed (the old mock)
    for vid, yaw in fast.items():
        assert np.median(_fly_heading(turbine_plan.trajectories[vid].t, yaw,
                                      yaw_torque=False)) < 3.0, vid
