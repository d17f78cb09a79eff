"""Airframe and position controller: hover, step response, tracking, limits, determinism."""

from __future__ import annotations

import math

import pytest

from sitl_mock.controller import PositionController, Setpoint, thrust_to_attitude
from sitl_mock.geo import MapProjection
from sitl_mock.physics import GRAVITY, Quadrotor, wrap_pi

DT = 1.0 / 250.0


def hovering(z: float = -5.0) -> tuple[Quadrotor, PositionController]:
    quad = Quadrotor(dt=DT)
    s = quad.state
    s.z, s.on_ground, s.thrust = z, False, quad.params.hover_thrust
    return quad, PositionController()


def fly(quad, ctrl, sp_of_t, seconds, wind=(0.0, 0.0, 0.0), record=None):
    n = int(round(seconds / DT))
    for i in range(n):
        sp = sp_of_t(i * DT)
        c = ctrl.update(sp, quad.state, DT)
        quad.step(c.roll, c.pitch, c.yaw_rate, c.thrust, *wind)
        if record is not None:
            record.append((i * DT, sp, quad.state.x, quad.state.y, quad.state.z))


def step_metrics(xs: list[float], target: float) -> dict[str, float]:
    t10 = next(i for i, x in enumerate(xs) if x >= 0.1 * target) * DT
    t90 = next(i for i, x in enumerate(xs) if x >= 0.9 * target) * DT
    band = 0.05 * target
    last_out = max((i for i, x in enumerate(xs) if abs(x - target) > band), default=0)
    return {"rise": t90 - t10, "overshoot": (max(xs) - target) / target,
            "settle": (last_out + 1) * DT}


def test_hover_is_an_equilibrium_at_hover_thrust():
    quad, ctrl = hovering()
    fly(quad, ctrl, lambda t: Setpoint(x=0, y=0, z=-5, yaw=0), 5.0)
    s = quad.state
    assert abs(s.z + 5.0) < 1e-3 and abs(s.vz) < 1e-3
    assert s.thrust == pytest.approx(quad.params.hover_thrust, abs=1e-3)


def test_free_fall_accelerates_at_g_and_stops_on_the_ground():
    quad = Quadrotor(dt=DT)
    quad.state.z, quad.state.on_ground = -10.0, False
    for _ in range(25):  # 0.1 s, no thrust
        quad.step(0, 0, 0, 0)
    # dv/dt = g - D v with SIH's linear drag D = 1 /s: v = g (1 - exp(-D t)) / D
    drag = quad.params.drag_z
    assert quad.state.vz == pytest.approx(GRAVITY * (1 - math.exp(-drag * 0.1)) / drag,
                                          rel=0.01)
    for _ in range(2000):
        quad.step(0, 0, 0, 0)
    assert quad.state.on_ground and quad.state.z == 0.0 and quad.state.vz == 0.0


def test_2m_step_settles_like_px4_on_sih():
    """PX4's gains on SIH's airframe (linear drag 1 /s): a slower rise than a drag-free
    airframe, the velocity integrator then pulls it in with a small overshoot."""
    quad, ctrl = hovering()
    xs: list[float] = []
    fly(quad, ctrl, lambda t: Setpoint(x=0, y=0, z=-5, yaw=0), 3.0)
    for _ in range(int(14 / DT)):
        c = ctrl.update(Setpoint(x=2.0, y=0.0, z=-5.0, yaw=0.0), quad.state, DT)
        quad.step(c.roll, c.pitch, c.yaw_rate, c.thrust)
        xs.append(quad.state.x)
        assert abs(quad.state.z + 5.0) < 0.15  # altitude held through the manoeuvre
    m = step_metrics(xs, 2.0)
    # documented in sitl_mock/README.md: rise ~2.0 s, overshoot ~6 %, 5 % settling ~6.3 s
    assert 1.5 <= m["rise"] <= 2.5, m
    assert 0.0 < m["overshoot"] <= 0.12, m
    assert m["settle"] <= 8.0, m
    assert abs(xs[-1] - 2.0) < 0.03


def smooth_trajectory(t: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """A 2.5 m-radius circle at 0.9 m/s (0.32 m/s^2) after a smooth 5 s spin-up."""
    r, w = 2.5, 0.36
    # phase phi(t) with phi'' ramping: phi' = w * s(t), s a smooth 0 -> 1 ramp over 5 s
    T = 5.0
    if t < T:
        u = t / T
        s = u * u * (3 - 2 * u)
        ds = 6 * u * (1 - u) / T
        phi = w * T * (u**3 - u**4 / 2)
        dphi, ddphi = w * s, w * ds
    else:
        phi, dphi, ddphi = w * T / 2 + w * (t - T), w, 0.0
    c, sn = math.cos(phi), math.sin(phi)
    pos = (r * c - r, r * sn, -5.0)
    vel = (-r * sn * dphi, r * c * dphi, 0.0)
    acc = (-r * c * dphi**2 - r * sn * ddphi, -r * sn * dphi**2 + r * c * ddphi, 0.0)
    return pos, vel, acc


@pytest.mark.parametrize("feedforward", [True, False])
def test_smooth_trajectory_tracking(feedforward: bool):
    quad, ctrl = hovering()

    def sp(t):
        p, v, a = smooth_trajectory(t)
        if not feedforward:
            return Setpoint(x=p[0], y=p[1], z=p[2], yaw=0.0)
        return Setpoint(*p, *v, *a, yaw=0.0)

    rec: list = []
    fly(quad, ctrl, sp, 30.0, record=rec)
    speeds = [math.hypot(*smooth_trajectory(t)[1][:2]) for t, *_ in rec]
    assert max(speeds) <= 1.0
    err = max(math.dist((x, y, z), (s.x, s.y, s.z)) for _, s, x, y, z in rec)
    if feedforward:
        # p/v/a feed-forward does not pay for SIH's drag (1 /s): PX4 lags by about
        # v / (K_v K_p) = 0.9 / 1.71 = 0.53 m, as real PX4 on SIH did (issue 15)
        assert 0.35 < err < 0.65, err
    else:
        # position-only tracking lags by about v / K_p and more: worse still
        assert err > 0.8, err


def test_drag_feed_forward_removes_the_lag():
    """Acceleration setpoint a + D v (D = SIH's drag) pays for the drag: tracking to a few cm."""
    quad, ctrl = hovering()
    drag = quad.params.drag_xy

    def sp(t):
        p, v, a = smooth_trajectory(t)
        return Setpoint(*p, *v, *(a[i] + drag * v[i] for i in range(3)), yaw=0.0)

    rec: list = []
    fly(quad, ctrl, sp, 30.0, record=rec)
    err = max(math.dist((x, y, z), (s.x, s.y, s.z)) for t, s, x, y, z in rec if t > 2.0)
    assert err < 0.08, err


def test_tilt_and_thrust_limits_hold_for_a_huge_step():
    quad, ctrl = hovering(-20.0)
    max_tilt = 0.0
    for _ in range(int(4 / DT)):
        c = ctrl.update(Setpoint(x=500.0, y=0, z=-20.0, yaw=0.0), quad.state, DT)
        assert 0.0 <= c.thrust <= 1.0 + 1e-9
        quad.step(c.roll, c.pitch, c.yaw_rate, c.thrust)
        tilt = math.acos(math.cos(quad.state.roll) * math.cos(quad.state.pitch))
        max_tilt = max(max_tilt, tilt)
    assert max_tilt <= math.radians(45.0) + 1e-3
    assert max_tilt > math.radians(30.0)  # it did lean into it
    assert abs(quad.state.z + 20.0) < 1.5  # vertical priority keeps altitude


def test_velocity_setpoint_and_yaw_rate():
    quad, ctrl = hovering()
    # against drag the velocity loop converges through its integrator (tau = P / I = 4.5 s)
    fly(quad, ctrl, lambda t: Setpoint(z=-5, vx=1.0, vy=-0.5, yaw_rate=0.5), 25.0)
    s = quad.state
    assert s.vx == pytest.approx(1.0, abs=0.05) and s.vy == pytest.approx(-0.5, abs=0.05)
    assert s.yaw_rate == pytest.approx(0.5, abs=0.05)


def test_wind_needs_tilt_and_gust_pushes_when_uncontrolled():
    quad, ctrl = hovering()
    fly(quad, ctrl, lambda t: Setpoint(x=0, y=0, z=-5, yaw=0), 20.0, wind=(0.0, 5.0, 0.0))
    # holding position in a 5 m/s easterly: lean into the wind, integrator holds the offset
    assert abs(quad.state.y) < 0.05
    assert quad.state.roll < -math.radians(5)  # roll left (west) against an eastward wind
    drifted = Quadrotor(dt=DT)
    drifted.state.z, drifted.state.on_ground, drifted.state.thrust = -50, False, 0.5
    for _ in range(500):
        drifted.step(0, 0, 0, 0.5, 0.0, 5.0, 0.0)
    assert drifted.state.vy > 1.0


def test_deterministic():
    runs = []
    for _ in range(2):
        quad, ctrl = hovering()
        fly(quad, ctrl, lambda t: Setpoint(x=3.0, y=-1.0, z=-4.0, yaw=1.0), 5.0)
        s = quad.state
        runs.append((s.x, s.y, s.z, s.vx, s.roll, s.yaw))
    assert runs[0] == runs[1]


def test_thrust_to_attitude_points_thrust_along_command():
    att = thrust_to_attitude(0.1, 0.0, -0.5, 0.0)  # accelerate north: pitch nose down
    assert att.pitch < 0 and abs(att.roll) < 1e-9
    att = thrust_to_attitude(0.0, 0.1, -0.5, 0.0)  # east: roll right
    assert att.roll > 0 and abs(att.pitch) < 1e-9
    assert wrap_pi(3 * math.pi) == pytest.approx(math.pi)


def test_map_projection_round_trip_and_scale():
    proj = MapProjection(47.397742, 8.545594, 488.0)
    x, y, z = proj.project(*proj.reproject(120.0, -75.0, -10.0))
    assert (x, y, z) == pytest.approx((120.0, -75.0, -10.0), abs=1e-6)
    # one degree of latitude along the meridian = R * pi / 180
    x, y = proj.project(48.397742, 8.545594)
    assert x == pytest.approx(6_371_000 * math.pi / 180, rel=1e-9) and abs(y) < 1e-6
    lat, lon, alt = proj.reproject(0, 0, -3)
    assert (lat, lon, alt) == (47.397742, 8.545594, 491.0)
