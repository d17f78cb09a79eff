"""Cascaded multicopter position controller, after PX4's ``PositionControl`` (mc_pos_control).

Per axis, with NaN meaning "not set" (as PX4's setpoints do):

    v_sp = K_p (p_sp - p) + v_ff                       (position P, velocity feed-forward;
                                                        |v_sp,xy| <= v_max,xy, prioritising the
                                                        position term; -v_up <= v_sp,z <= v_dn)
    a_sp = a_ff + K_v (v_sp - v) + K_i int(v_sp - v) - K_d dv/dt   (velocity PID, acc feed-fwd)

Acceleration to attitude and thrust (PX4 ``_accelerationControl`` / ``thrustToAttitude``):

    b3_d = normalise(-a_sp,x, -a_sp,y, g)               (desired body z axis, tilt <= tilt_max)
    u_z  = a_sp,z u_hover / g - u_hover                 (vertical normalised thrust, NED)
    u    = min(u_z / (e3 . b3_d), -u_min) b3_d          (collective thrust vector)

then vertical priority with a horizontal margin, thrust saturation, tracking anti-windup on the
horizontal integrator (gain 2 / K_v) and conditional integration vertically. Roll and pitch
come from b3_d expressed in the yaw-aligned frame: phi = asin(-b3'_y), theta = atan2(b3'_x,
b3'_z). Gains default to PX4's (MPC_XY_P 0.95, MPC_XY_VEL_P/I/D_ACC 1.8/0.4/0.2, MPC_Z_P 1,
MPC_Z_VEL_P/I_ACC 4/2, MPC_TILTMAX_AIR 45 deg, MPC_THR_HOVER 0.5, MPC_THR_MIN 0.12).
Structure and anti-windup follow PX4 ``PositionControl.cpp`` (``_positionControl``,
``_velocityControl``, ``_accelerationControl``); in OFFBOARD the trajectory setpoint reaches
it unshaped and only the velocity setpoint is limited (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN,
``MulticopterPositionControl::Run``): PX4 does not limit offboard accelerations to MPC_ACC_*
(those shape its automatic modes), only tilt and thrust bound them.

Yaw (PX4 ``mc_att_control`` ``AttitudeControl::update``): the heading error Δ = wrap(ψ_sp − ψ)
is scaled by MC_YAW_WEIGHT w inside the attitude error (the delta-yaw quaternion's angle times
w, error 2·sin(w·Δ/2)) and ``setProportionalGain`` divides the yaw gain by w to compensate,
so the rate setpoint is, for a level vehicle,

    r_sp = (MC_YAW_P / w) * 2 sin(w * Δ / 2) + r_ff  ≈  MC_YAW_P * Δ + r_ff,
    |r_sp| <= MC_YAWRATE_MAX

(fitted on real PX4 SIH ULogs: r_sp = 2.7–2.8·Δ + 0.95–0.98·r_ff). With yaw only (r_ff = 0)
the heading lags a turning plan by r / MC_YAW_P = r / 2.8 s, plus the rate loop's lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sitl_mock.physics import GRAVITY, QuadState, wrap_pi

NAN = float("nan")


_finite = math.isfinite  # NaN (not set) and infinities are not controlled


@dataclass(slots=True)
class Setpoint:
    """A local-NED trajectory setpoint; NaN components are not controlled (PX4 semantics)."""

    x: float = NAN
    y: float = NAN
    z: float = NAN
    vx: float = NAN
    vy: float = NAN
    vz: float = NAN
    afx: float = NAN
    afy: float = NAN
    afz: float = NAN
    yaw: float = NAN
    yaw_rate: float = NAN

    def has_position(self) -> bool:
        return _finite(self.x) or _finite(self.y) or _finite(self.z)

    def copy(self) -> Setpoint:
        return Setpoint(
            self.x, self.y, self.z, self.vx, self.vy, self.vz,
            self.afx, self.afy, self.afz, self.yaw, self.yaw_rate,
        )


@dataclass(slots=True)
class ControllerParams:
    """PX4 multicopter position-control parameters (names in comments)."""

    xy_p: float = 0.95  # MPC_XY_P
    z_p: float = 1.0  # MPC_Z_P
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC
    xy_vel_d: float = 0.2  # MPC_XY_VEL_D_ACC
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC
    z_vel_d: float = 0.0  # MPC_Z_VEL_D_ACC
    xy_vel_max: float = 12.0  # MPC_XY_VEL_MAX
    z_vel_max_up: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    yaw_gain: float = 2.8  # MC_YAW_P (the weight is compensated, see the module docstring)
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT
    yaw_rate_max: float = math.radians(200.0)  # MC_YAWRATE_MAX
    thr_hover: float = 0.5  # MPC_THR_HOVER
    thr_min: float = 0.12  # MPC_THR_MIN
    thr_max: float = 1.0  # MPC_THR_MAX
    thr_xy_margin: float = 0.3  # MPC_THR_XY_MARG


@dataclass(slots=True)
class AttitudeCommand:
    """Roll and pitch angles, yaw-rate command (rad/s) and normalised collective thrust."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw_rate: float = 0.0
    thrust: float = 0.0


@dataclass
class PositionController:
    """Tracks a :class:`Setpoint`; ``update`` returns the attitude and thrust command."""

    params: ControllerParams = field(default_factory=ControllerParams)
    int_x: float = 0.0
    int_y: float = 0.0
    int_z: float = 0.0
    yaw_sp: float = NAN
    # last computed velocity setpoint (for telemetry / tests)
    vel_sp: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        """Reset the integrators (PX4 does so while landed)."""
        self.int_x = self.int_y = self.int_z = 0.0

    def apply_px4_params(self, get) -> None:
        """Take the gains and limits from PX4 parameters (``get(name) -> value``)."""
        p = self.params
        p.xy_p, p.z_p = get("MPC_XY_P"), get("MPC_Z_P")
        p.xy_vel_p, p.xy_vel_i = get("MPC_XY_VEL_P_ACC"), get("MPC_XY_VEL_I_ACC")
        p.xy_vel_d = get("MPC_XY_VEL_D_ACC")
        p.z_vel_p, p.z_vel_i, p.z_vel_d = (get("MPC_Z_VEL_P_ACC"), get("MPC_Z_VEL_I_ACC"),
                                           get("MPC_Z_VEL_D_ACC"))
        p.xy_vel_max = get("MPC_XY_VEL_MAX")
        p.z_vel_max_up, p.z_vel_max_dn = get("MPC_Z_VEL_MAX_UP"), get("MPC_Z_VEL_MAX_DN")
        p.tilt_max = math.radians(get("MPC_TILTMAX_AIR"))
        p.thr_hover = get("MPC_THR_HOVER")
        p.thr_min, p.thr_max = get("MPC_THR_MIN"), get("MPC_THR_MAX")
        p.thr_xy_margin = get("MPC_THR_XY_MARG")
        p.yaw_gain = get("MC_YAW_P")
        p.yaw_weight = min(max(get("MC_YAW_WEIGHT"), 0.0), 1.0)
        p.yaw_rate_max = math.radians(get("MC_YAWRATE_MAX"))

    def update(self, sp: Setpoint, s: QuadState, dt: float) -> AttitudeCommand:
        """One control step (the module's equations). Long because it is PX4's
        ``PositionControl::update`` in one piece: position, velocity and acceleration stages
        share their NaN handling and anti-windup state, and splitting them would scatter it."""
        p = self.params
        fin = _finite
        # --- position P + velocity feed-forward -------------------------------------------
        vpx = p.xy_p * (sp.x - s.x) if fin(sp.x) else NAN
        vpy = p.xy_p * (sp.y - s.y) if fin(sp.y) else NAN
        vpz = p.z_p * (sp.z - s.z) if fin(sp.z) else NAN
        vsx = _add_nan(vpx, sp.vx)
        vsy = _add_nan(vpy, sp.vy)
        vsz = _add_nan(vpz, sp.vz)
        # horizontal limit, prioritising the position term over the feed-forward
        if fin(vsx) and fin(vsy):
            pos_x = vpx if fin(vpx) else 0.0
            pos_y = vpy if fin(vpy) else 0.0
            vsx, vsy = _constrain_xy(pos_x, pos_y, vsx - pos_x, vsy - pos_y, p.xy_vel_max)
        if fin(vsz):
            vsz = min(max(vsz, -p.z_vel_max_up), p.z_vel_max_dn)
        self.vel_sp = (vsx, vsy, vsz)

        # --- velocity PID + acceleration feed-forward (NaN or infinite: 0) ------------------
        self.int_z = min(max(self.int_z, -GRAVITY), GRAVITY)
        ex = vsx - s.vx if fin(vsx) else NAN
        ey = vsy - s.vy if fin(vsy) else NAN
        ez = vsz - s.vz if fin(vsz) else NAN
        asx = sp.afx if fin(sp.afx) else 0.0
        asy = sp.afy if fin(sp.afy) else 0.0
        asz = sp.afz if fin(sp.afz) else 0.0
        if fin(ex):
            asx = asx + p.xy_vel_p * ex + self.int_x - p.xy_vel_d * s.ax
            if not fin(asx):
                asx = 0.0
        if fin(ey):
            asy = asy + p.xy_vel_p * ey + self.int_y - p.xy_vel_d * s.ay
            if not fin(asy):
                asy = 0.0
        if fin(ez):
            asz = asz + p.z_vel_p * ez + self.int_z - p.z_vel_d * s.az
            if not fin(asz):
                asz = 0.0

        # --- acceleration -> thrust vector ---------------------------------------------------
        bx, by, bz = -asx, -asy, GRAVITY
        n = math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx / n, by / n, bz / n
        bx, by, bz = _limit_tilt(bx, by, bz, p.tilt_max)
        coll = asz * (p.thr_hover / GRAVITY) - p.thr_hover
        coll /= bz
        coll = min(coll, -p.thr_min)
        tx, ty, tz = bx * coll, by * coll, bz * coll

        # vertical anti-windup
        if ez == ez and ((tz >= -p.thr_min and ez >= 0.0) or (tz <= -p.thr_max and ez <= 0.0)):
            ez = 0.0
        # vertical priority with a horizontal margin
        txy = math.hypot(tx, ty)
        tmax2 = p.thr_max * p.thr_max
        alloc_xy = min(txy, p.thr_xy_margin)
        tz = max(tz, -math.sqrt(tmax2 - alloc_xy * alloc_xy))
        txy_max2 = tmax2 - tz * tz
        txy_max = math.sqrt(txy_max2) if txy_max2 > 0.0 else 0.0
        if txy > txy_max:
            tx, ty = tx / txy * txy_max, ty / txy * txy_max
        # tracking anti-windup horizontally
        g_h = GRAVITY / p.thr_hover
        prod_x, prod_y = tx * g_h, ty * g_h
        if asx * asx + asy * asy > prod_x * prod_x + prod_y * prod_y:
            lim_x, lim_y = prod_x, prod_y
        else:
            lim_x, lim_y = asx, asy
        arw = 2.0 / p.xy_vel_p
        if ex == ex:
            ex -= arw * (asx - lim_x)
            self.int_x += ex * p.xy_vel_i * dt
        if ey == ey:
            ey -= arw * (asy - lim_y)
            self.int_y += ey * p.xy_vel_i * dt
        if ez == ez:
            self.int_z += ez * p.z_vel_i * dt

        # --- yaw (PositionControl::update: NaN yaw -> current heading, NaN rate -> 0) --------
        yaw_rate_ok = fin(sp.yaw_rate)
        if fin(sp.yaw):
            self.yaw_sp = sp.yaw
        elif yaw_rate_ok:
            self.yaw_sp = s.yaw  # rate control only: no heading error
        elif not fin(self.yaw_sp):
            self.yaw_sp = s.yaw
        ff = sp.yaw_rate if yaw_rate_ok else 0.0
        rate = yaw_rate_setpoint(wrap_pi(self.yaw_sp - s.yaw), ff, p.yaw_gain, p.yaw_weight)
        rate = max(-p.yaw_rate_max, min(p.yaw_rate_max, rate))
        # roll and pitch in the frame of the current heading: PX4's attitude controller gives
        # the thrust direction priority over the heading (reduced attitude, MC_YAW_WEIGHT)
        att = thrust_to_attitude(tx, ty, tz, s.yaw)
        att.yaw_rate = rate
        return att


def yaw_rate_setpoint(error: float, ff: float, gain: float, weight: float) -> float:
    """PX4's yaw-rate setpoint for a heading error (rad) and a feed-forward (rad/s), level:
    (P / w)·2·sin(w·Δ/2) + r_ff, before the MC_YAWRATE_MAX limit; w = 0: r_ff alone (PX4 then
    leaves the heading uncontrolled and does not divide P)."""
    if weight <= 1e-4:
        return ff
    return gain / weight * 2.0 * math.sin(weight * error / 2.0) + ff


def thrust_to_attitude(tx: float, ty: float, tz: float, yaw: float) -> AttitudeCommand:
    """Collective thrust vector (normalised, NED) and yaw -> roll, pitch, |thrust| (the yaw
    rate is left 0 for the caller)."""
    mag = math.sqrt(tx * tx + ty * ty + tz * tz)
    if mag < 1e-6:
        return AttitudeCommand(0.0, 0.0, 0.0, 0.0)
    bx, by, bz = -tx / mag, -ty / mag, -tz / mag  # body z axis
    cy, sy = math.cos(yaw), math.sin(yaw)
    bxp = cy * bx + sy * by
    byp = -sy * bx + cy * by
    roll = math.asin(max(-1.0, min(1.0, -byp)))
    pitch = math.atan2(bxp, bz)
    return AttitudeCommand(roll, pitch, 0.0, mag)


def _add_nan(a: float, b: float) -> float:
    """PX4 ``addIfNotNan``: NaN + x = x, x + NaN = x."""
    if a != a:
        return b if _finite(b) else NAN
    if _finite(b):
        return a + b
    return a


def _constrain_xy(px: float, py: float, fx: float, fy: float, vmax: float) -> tuple:
    """PX4 ``ControlMath::constrainXY``: |v| <= vmax, keeping v_pos and as much of v_ff."""
    sx, sy = px + fx, py + fy
    if math.hypot(sx, sy) <= vmax:
        return sx, sy
    if math.hypot(px, py) >= vmax:
        n = math.hypot(px, py)
        return px / n * vmax, py / n * vmax
    if math.hypot(fx, fy) < 1e-3:
        return px, py
    # find s >= 0 such that |p + s f_unit| = vmax
    fn = math.hypot(fx, fy)
    ux, uy = fx / fn, fy / fn
    b = px * ux + py * uy
    c = px * px + py * py - vmax * vmax
    s = -b + math.sqrt(max(b * b - c, 0.0))
    return px + s * ux, py + s * uy


def _limit_tilt(bx: float, by: float, bz: float, max_angle: float) -> tuple:
    """PX4 ``ControlMath::limitTilt`` of the unit body z axis against world down."""
    dot = max(-1.0, min(1.0, bz))
    angle = math.acos(dot)
    if angle <= max_angle:
        return bx, by, bz
    rx, ry = bx, by
    rn = math.hypot(rx, ry)
    if rn < 1e-9:
        rx, ry, rn = 1.0, 0.0, 1.0
    s = math.sin(max_angle)
    return s * rx / rn, s * ry / rn, math.cos(max_angle)
