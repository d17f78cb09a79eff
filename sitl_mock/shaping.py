"""Jerk-limited kinematic shaping of a target, as ArduPilot's ``AP_Math/control.cpp``.

ArduCopter's position controller (``AC_PosControl``) does not chase a GUIDED target directly:
it moves a *desired* position/velocity/acceleration towards the input with bounded velocity,
acceleration and jerk, and tracks that. Per axis group (xy as a vector, z as a scalar):

    sqrt_controller(e, k, a):  k e                      for |e| <= a / k²
                               sign(e) sqrt(2 a (|e| - a / (2 k²)))   beyond (never overshoots
                               the error in one step)
    shape_pos_vel_accel:  v_t = sqrt_controller(p_in - p, K_v, a_tc) (|v_t| <= v_max) + v_in,
                          K_v = j_max / (2 a_max), a_tc = a_max / 2
    shape_vel_accel:      a_t = sqrt_controller(v_t - v, K_a, j_max) (|a_t| <= a_max) + a_in,
                          K_a = j_max / a_max, total |a_t| <= a_max when limit_total
    shape_accel:          a <- a + clamp(a_t - a, ±j_max dt)
    update_pos_vel_accel: p <- p + v dt + a dt²/2, v <- v + a dt

PX4's automatic modes (Hold, Return, Land, Takeoff) likewise fly jerk-limited trajectories
(``VelocitySmoothing`` with MPC_JERK_AUTO, MPC_ACC_HOR, MPC_XY_CRUISE); the mock uses the same
shaper for them with PX4's limits.
"""

from __future__ import annotations

import math


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        linear = second_ord_lim / (p * p)
        if error > linear:
            rate = math.sqrt(2.0 * second_ord_lim * (error - linear / 2.0))
        elif error < -linear:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - linear / 2.0))
        else:
            rate = error * p
    if dt > 0.0:
        lim = abs(error) / dt
        rate = max(-lim, min(lim, rate))
    return rate


def sqrt_controller_2d(ex: float, ey: float, p: float, second_ord_lim: float,
                       dt: float) -> tuple[float, float]:
    n = math.hypot(ex, ey)
    if n < 1e-12:
        return 0.0, 0.0
    r = sqrt_controller(n, p, second_ord_lim, dt)
    return ex / n * r, ey / n * r


def _limit_2d(x: float, y: float, lim: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if lim > 0.0 and n > lim:
        return x / n * lim, y / n * lim
    return x, y


class Shaper2D:
    """The desired horizontal (p, v, a) moved towards an input with v/a/jerk limits."""

    __slots__ = ("px", "py", "vx", "vy", "ax", "ay")

    def __init__(self) -> None:
        self.px = self.py = self.vx = self.vy = self.ax = self.ay = 0.0

    def reset(self, px: float, py: float, vx: float = 0.0, vy: float = 0.0) -> None:
        self.px, self.py, self.vx, self.vy = px, py, vx, vy
        self.ax = self.ay = 0.0

    def advance(self, dt: float) -> None:
        self.px += self.vx * dt + 0.5 * self.ax * dt * dt
        self.py += self.vy * dt + 0.5 * self.ay * dt * dt
        self.vx += self.ax * dt
        self.vy += self.ay * dt

    def shape_vel(self, vx_in: float, vy_in: float, ax_in: float, ay_in: float,
                  a_max: float, j_max: float, dt: float, limit_total: bool = True) -> None:
        ka = j_max / a_max
        tx, ty = sqrt_controller_2d(vx_in - self.vx, vy_in - self.vy, ka, j_max, dt)
        tx, ty = _limit_2d(tx, ty, a_max)
        tx, ty = tx + ax_in, ty + ay_in
        if limit_total:
            tx, ty = _limit_2d(tx, ty, a_max)
        dx, dy = _limit_2d(tx - self.ax, ty - self.ay, j_max * dt)
        self.ax += dx
        self.ay += dy

    def shape_pos(self, px_in: float, py_in: float, vx_in: float, vy_in: float,
                  ax_in: float, ay_in: float, v_max: float, a_max: float, j_max: float,
                  dt: float, limit_total: bool = True) -> None:
        kv = 0.5 * j_max / a_max
        vx, vy = sqrt_controller_2d(px_in - self.px, py_in - self.py, kv, 0.5 * a_max, dt)
        vx, vy = _limit_2d(vx, vy, v_max)
        self.shape_vel(vx + vx_in, vy + vy_in, ax_in, ay_in, a_max, j_max, dt, limit_total)


class Shaper1D:
    """The desired vertical (p, v, a), NED (down positive), with asymmetric limits."""

    __slots__ = ("p", "v", "a")

    def __init__(self) -> None:
        self.p = self.v = self.a = 0.0

    def reset(self, p: float, v: float = 0.0) -> None:
        self.p, self.v, self.a = p, v, 0.0

    def advance(self, dt: float) -> None:
        self.p += self.v * dt + 0.5 * self.a * dt * dt
        self.v += self.a * dt

    def shape_vel(self, v_in: float, a_in: float, a_up: float, a_dn: float, j_max: float,
                  dt: float, limit_total: bool = True) -> None:
        err = v_in - self.v
        # NED: a negative acceleration points up
        a_lim = a_dn if err > 0 else a_up
        t = sqrt_controller(err, j_max / a_lim, j_max, dt)
        t = max(-a_up, min(a_dn, t)) + a_in
        if limit_total:
            t = max(-a_up, min(a_dn, t))
        self.a += max(-j_max * dt, min(j_max * dt, t - self.a))

    def shape_pos(self, p_in: float, v_in: float, a_in: float, v_up: float, v_dn: float,
                  a_up: float, a_dn: float, j_max: float, dt: float,
                  limit_total: bool = True) -> None:
        a_min = min(a_up, a_dn)
        kv = 0.5 * j_max / max(a_up, a_dn)
        v = sqrt_controller(p_in - self.p, kv, 0.5 * a_min, dt)
        v = max(-v_up, min(v_dn, v))
        self.shape_vel(v + v_in, a_in, a_up, a_dn, j_max, dt, limit_total)
