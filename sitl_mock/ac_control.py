"""ArduCopter's position controller (``AC_PosControl``) with its input shaping, for GUIDED and
the automatic modes of the ArduPilot flavour.

A target (position, velocity, acceleration; any of them) does not go to the PID loops directly:
the controller keeps a *desired* trajectory and moves it towards the target with the limits of
the mode (GUIDED: horizontal speed WPNAV_SPEED, acceleration WPNAV_ACCEL, jerk PSC_JERK_XY;
vertical WPNAV_SPEED_UP/DN, WPNAV_ACCEL_Z, PSC_JERK_Z; see :mod:`sitl_mock.shaping`). A target
with velocity (and acceleration) is dead-reckoned between updates, as ArduCopter's
``ModeGuided::posvelaccel_control_run`` advances it. The desired trajectory is then tracked:

    v_t = sqrt_controller(p_d - p, PSC_POSXY_P, a_max) + v_d
    a_t = PSC_VELXY_P (v_t - v) + PSC_VELXY_I ∫(v_t - v) + PSC_VELXY_D d(v_t - v)/dt + a_d
    |a_t,xy| <= g tan(ANGLE_MAX)                                 (lean angle limit)
    vertical: v_t,z = sqrt_controller(p_d,z - p_z, PSC_POSZ_P, a_z) + v_d,z,
              a_t,z = PSC_VELZ_P (v_t,z - v_z) + a_d,z

and turned into lean angles and thrust (``accel_to_lean_angles``, thrust = hover (g - a_z) /
(g cos tilt)). Yaw, as GUIDED's auto-yaw and ``input_thrust_vector_heading``: the target heading
psi_t moves with the target's yaw rate r_t (ANGLE_RATE: a yaw with its rate is dead-reckoned; a
yaw without a rate holds still); the attitude target psi_a follows it, shaped:

    r_h   = clip(r_t, +-S)                 S = ATC_SLEW_YAW (or ATC_RATE_Y_MAX if smaller)
    w_d   = clip(r_h + sqrt_controller(wrap(psi_t - psi_a), 1/ATC_INPUT_TC, A), +-S)
    w_a  += clip(w_d - w_a, +-A dt),  psi_a += w_a dt            A = ATC_ACCEL_Y_MAX
    rate  = ATC_ANG_YAW_P wrap(psi_a - psi) + w_a,  |rate| <= ATC_RATE_Y_MAX (0: none)

So no heading turns faster than 60 deg/s by default, whatever the plan asks.

So a GUIDED vehicle flies a target within WPNAV_ACCEL: a replanned trajectory that asks for
5 m/s² is smoothed to 2.5 m/s² by default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_mock.controller import AttitudeCommand, Setpoint, thrust_to_attitude
from sitl_mock.physics import GRAVITY, wrap_pi
from sitl_mock.shaping import Shaper1D, Shaper2D, sqrt_controller, sqrt_controller_2d

#: finite (neither NaN nor infinite): ``math.isfinite``, one C call for the float targets
_fin = math.isfinite


@dataclass
class ACParams:
    """ArduCopter parameters in SI units (converted from cm, cm/s, cdeg by the flavour)."""

    speed_xy: float = 10.0  # WPNAV_SPEED
    speed_up: float = 2.5  # WPNAV_SPEED_UP
    speed_dn: float = 1.5  # WPNAV_SPEED_DN
    accel_xy: float = 2.5  # WPNAV_ACCEL
    accel_z: float = 1.0  # WPNAV_ACCEL_Z
    jerk_xy: float = 5.0  # PSC_JERK_XY
    jerk_z: float = 5.0  # PSC_JERK_Z
    pos_xy_p: float = 1.0  # PSC_POSXY_P
    vel_xy_p: float = 2.0  # PSC_VELXY_P
    vel_xy_i: float = 1.0  # PSC_VELXY_I
    vel_xy_d: float = 0.5  # PSC_VELXY_D
    pos_z_p: float = 1.0  # PSC_POSZ_P
    vel_z_p: float = 5.0  # PSC_VELZ_P
    vel_z_i: float = 0.0
    angle_max: float = math.radians(30.0)  # ANGLE_MAX
    yaw_p: float = 4.5  # ATC_ANG_YAW_P
    yaw_rate_max: float = 0.0  # ATC_RATE_Y_MAX (0: no limit)
    slew_yaw: float = math.radians(60.0)  # ATC_SLEW_YAW 6000 cdeg/s
    accel_yaw: float = math.radians(270.0)  # ATC_ACCEL_Y_MAX 27000 cdeg/s^2
    input_tc: float = 0.15  # ATC_INPUT_TC
    hover_thrust: float = 0.5
    thr_min: float = 0.05


class ACPosControl:
    """The shaped desired trajectory and its P/PID tracking (one vehicle)."""

    def __init__(self, params: ACParams | None = None) -> None:
        self.p = params or ACParams()
        self.xy = Shaper2D()
        self.z = Shaper1D()
        self.int_x = self.int_y = self.int_z = 0.0
        self._prev_ex = self._prev_ey = 0.0
        self._dfx = self._dfy = 0.0
        self.yaw_target = math.nan
        self.att_yaw = math.nan  # the shaped attitude target heading and its rate
        self.att_rate = 0.0
        self.initialised = False
        # the current input (target), dead-reckoned with its own velocity / acceleration
        self._in: Setpoint | None = None
        self._last_given: Setpoint | None = None  # the flavour's last target object
        # limits of the current mode (GUIDED / auto), set by the flavour
        self.limits = (self.p.speed_xy, self.p.accel_xy, self.p.speed_up, self.p.speed_dn,
                       self.p.accel_z)

    def reset(self, s) -> None:
        """Start the desired trajectory at the current state (entering a mode, taking off)."""
        self.xy.reset(s.x, s.y, s.vx, s.vy)
        self.z.reset(s.z, s.vz)
        self.int_x = self.int_y = 0.0
        self.int_z = 0.0
        self._prev_ex = self._prev_ey = 0.0
        self._dfx = self._dfy = 0.0
        self.yaw_target = s.yaw
        self.att_yaw = s.yaw
        self.att_rate = 0.0
        self._in = None
        self._last_given = None
        self.initialised = True

    def set_target(self, sp: Setpoint) -> None:
        """A new target (a GUIDED SET_POSITION_TARGET or an auto-mode goal)."""
        self._in = sp.copy()
        if _fin(sp.yaw):
            self.yaw_target = sp.yaw

    @property
    def input(self) -> Setpoint | None:
        """The current (dead-reckoned) target."""
        return self._in

    def _advance_input(self, dt: float) -> Setpoint | None:
        sp = self._in
        if sp is None:
            return None
        ax = sp.afx if _fin(sp.afx) else 0.0
        ay = sp.afy if _fin(sp.afy) else 0.0
        az = sp.afz if _fin(sp.afz) else 0.0
        if _fin(sp.vx) and _fin(sp.vy):
            if _fin(sp.x) and _fin(sp.y):
                sp.x += sp.vx * dt + 0.5 * ax * dt * dt
                sp.y += sp.vy * dt + 0.5 * ay * dt * dt
            sp.vx += ax * dt
            sp.vy += ay * dt
        if _fin(sp.vz):
            if _fin(sp.z):
                sp.z += sp.vz * dt + 0.5 * az * dt * dt
            sp.vz += az * dt
        return sp

    def update(self, s, dt: float) -> AttitudeCommand:
        p = self.p
        if not self.initialised:
            self.reset(s)
        v_xy, a_xy, v_up, v_dn, a_z = self.limits
        sp = self._advance_input(dt)
        # --- shaping of the desired trajectory towards the input ------------------------------
        self.xy.advance(dt)
        self.z.advance(dt)
        if sp is not None:
            ax = sp.afx if _fin(sp.afx) else 0.0
            ay = sp.afy if _fin(sp.afy) else 0.0
            if _fin(sp.x) and _fin(sp.y):
                vx = sp.vx if _fin(sp.vx) else 0.0
                vy = sp.vy if _fin(sp.vy) else 0.0
                self.xy.shape_pos(sp.x, sp.y, vx, vy, ax, ay, v_xy, a_xy, p.jerk_xy, dt)
            elif _fin(sp.vx) and _fin(sp.vy):
                vx, vy = sp.vx, sp.vy
                n = math.hypot(vx, vy)
                if n > v_xy:
                    vx, vy = vx / n * v_xy, vy / n * v_xy
                self.xy.shape_vel(vx, vy, ax, ay, a_xy, p.jerk_xy, dt)
            else:
                self.xy.shape_vel(0.0, 0.0, 0.0, 0.0, a_xy, p.jerk_xy, dt)
            az = sp.afz if _fin(sp.afz) else 0.0
            if _fin(sp.z):
                vz = sp.vz if _fin(sp.vz) else 0.0
                self.z.shape_pos(sp.z, vz, az, v_up, v_dn, a_z, a_z, p.jerk_z, dt)
            elif _fin(sp.vz):
                self.z.shape_vel(max(-v_up, min(v_dn, sp.vz)), az, a_z, a_z, p.jerk_z, dt)
            else:
                self.z.shape_vel(0.0, 0.0, a_z, a_z, p.jerk_z, dt)
            if _fin(sp.yaw_rate):
                base = self.yaw_target if _fin(self.yaw_target) else s.yaw
                self.yaw_target = wrap_pi(base + sp.yaw_rate * dt)
        else:
            self.xy.shape_vel(0.0, 0.0, 0.0, 0.0, a_xy, p.jerk_xy, dt)
            self.z.shape_vel(0.0, 0.0, a_z, a_z, p.jerk_z, dt)
        # --- horizontal P + velocity PID -------------------------------------------------------
        d = self.xy
        cx, cy = sqrt_controller_2d(d.px - s.x, d.py - s.y, p.pos_xy_p, a_xy, dt)
        vtx, vty = cx + d.vx, cy + d.vy
        ex, ey = vtx - s.vx, vty - s.vy
        # derivative of the velocity error, low-pass filtered (AC_PID filters D at 5 Hz)
        alpha = dt / (dt + 1.0 / (2.0 * math.pi * 5.0))
        self._dfx += alpha * ((ex - self._prev_ex) / dt - self._dfx)
        self._dfy += alpha * ((ey - self._prev_ey) / dt - self._dfy)
        self._prev_ex, self._prev_ey = ex, ey
        atx = p.vel_xy_p * ex + self.int_x + p.vel_xy_d * self._dfx + d.ax
        aty = p.vel_xy_p * ey + self.int_y + p.vel_xy_d * self._dfy + d.ay
        a_lim = GRAVITY * math.tan(p.angle_max)
        n = math.hypot(atx, aty)
        limited = n > a_lim
        if limited:
            atx, aty = atx / n * a_lim, aty / n * a_lim
        else:  # integrate unless saturated (AC_PID limit flag)
            self.int_x += p.vel_xy_i * ex * dt
            self.int_y += p.vel_xy_i * ey * dt
            ni = math.hypot(self.int_x, self.int_y)
            if ni > a_lim:
                self.int_x, self.int_y = self.int_x / ni * a_lim, self.int_y / ni * a_lim
        # --- vertical ------------------------------------------------------------------------
        cz = sqrt_controller(self.z.p - s.z, p.pos_z_p, a_z, dt)
        vtz = max(-v_up, min(v_dn, cz + self.z.v))
        ez = vtz - s.vz
        atz = p.vel_z_p * ez + self.int_z + self.z.a
        self.int_z += p.vel_z_i * ez * dt
        # --- thrust vector (NED, normalised): horizontal part from the lean acceleration,
        # vertical part holding (g - a_z); its length grows with tilt (cos tilt compensation)
        thr = p.hover_thrust / GRAVITY
        tz = min(-p.thr_min, (atz - GRAVITY) * thr)
        # roll/pitch in the frame of the current heading: the attitude controller achieves the
        # thrust direction first (reduced attitude), whatever the heading error
        att = thrust_to_attitude(atx * thr, aty * thr, tz, s.yaw)
        att.yaw_rate = self._yaw_rate(sp, s, dt)
        return att

    def _yaw_rate(self, sp: Setpoint | None, s, dt: float) -> float:
        """The yaw-rate command: the heading target shaped as described in the module."""
        p = self.p
        if not _fin(self.att_yaw):
            self.att_yaw, self.att_rate = s.yaw, 0.0
        ff = sp.yaw_rate if sp is not None and _fin(sp.yaw_rate) else 0.0
        rate_only = sp is not None and _fin(sp.yaw_rate) and not _fin(sp.yaw)
        yt = self.yaw_target if _fin(self.yaw_target) else s.yaw
        if rate_only:
            yt = self.att_yaw  # RATE: no heading to reach, only the rate
        slew = p.slew_yaw if p.slew_yaw > 0 else math.inf
        heading_rate = max(-slew, min(slew, ff))
        err = wrap_pi(yt - self.att_yaw)
        desired = heading_rate + sqrt_controller(err, 1.0 / max(p.input_tc, 0.01), p.accel_yaw,
                                                 dt)
        desired = max(-slew, min(slew, desired))
        if p.accel_yaw > 0:
            step = p.accel_yaw * dt
            desired = max(self.att_rate - step, min(self.att_rate + step, desired))
        self.att_rate = desired
        self.att_yaw = wrap_pi(self.att_yaw + self.att_rate * dt)
        rate = p.yaw_p * wrap_pi(self.att_yaw - s.yaw) + self.att_rate
        if p.yaw_rate_max > 0:
            rate = max(-p.yaw_rate_max, min(p.yaw_rate_max, rate))
        return rate
