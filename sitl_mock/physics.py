"""Quadrotor translational dynamics in the local NED frame (x north, y east, z down).

State: position p, velocity v, Euler angles (roll phi, pitch theta, yaw psi; ZYX, R = Rz Ry Rx)
and normalised collective thrust u in [0, 1] (u = ``hover_thrust`` holds the weight).

    b3     = R e3 = [c_psi s_theta c_phi + s_psi s_phi,
                     s_psi s_theta c_phi - c_psi s_phi,
                     c_theta c_phi]                      (body z axis, pointing down)
    T      = u g / u_hover                               (specific thrust, m/s^2)
    dv/dt  = g e3 - T b3 - D (v - w)                     (gravity, thrust along -b3, linear drag
                                                         against the air velocity w = wind)
    dp/dt  = v

Actuation is a first-order response to the commands (time constants ``tau_att`` for the roll
and pitch angles, ``tau_yaw_rate`` for the yaw *rate*, limited to ``yaw_rate_max``,
``tau_thrust`` for the motors), each discretised exactly: x <- x + (1 - exp(-dt / tau))
(x_cmd - x). Commanded tilt is limited to ``tilt_max`` and thrust to [0, ``thrust_max``].
The yaw rate's change per step is also bounded by the yaw torque the rotors have,
|Δr| <= ``yaw_accel_max``·dt (None: unbounded). PX4 SIH (``sih.cpp``: yaw moment
M_z = SIH_Q_MAX·(u0 + u1 − u2 − u3), inertia SIH_IZZ): each rotor can move at most
min(u_h, 1 − u_h) from the hover command u_h, so |ψ̈| <= 4·SIH_Q_MAX·min(u_h, 1 − u_h)/SIH_IZZ
= 6.7 rad/s² at u_h = 0.5; and the yaw-rate loop (rate P, gain K; the allocation spreads a
normalised yaw torque τ_n over the rotors as u_i = ±τ_n/(4·CT·KM)) gives
ψ̈ = K·P·SIH_Q_MAX/(SIH_IZZ·CT·KM)·(r_sp − r), a time constant
τ_r = SIH_IZZ·CT·KM/(K·P·SIH_Q_MAX) = 0.49 s with PX4's defaults (``sitl_mock.px4``).

Drag is linear in the air-relative velocity, per unit mass (1/s). The PX4 preset is PX4's
simulator-in-hardware quadrotor SIH: mass 1 kg, first-order drag SIH_KDV = 1.0 N/(m/s) on all
three axes (``F_a = -K_DV v``, PX4 ``sih.cpp``), so D = 1.0 /s; that drag is what makes real PX4
lag a plan that does not pay for it (issue 15). Ground contact at z = 0 (flat ground at the origin's
altitude): the ground bears the weight (z, v_z clamped, no sliding, attitude levelled).

Integration is semi-implicit Euler (v first, then p) at a fixed dt; with the same inputs the
trajectory is bit-for-bit deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

GRAVITY = 9.80665  # m/s^2, PX4 CONSTANTS_ONE_G


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@dataclass(slots=True)
class QuadParams:
    """Airframe constants; the defaults are PX4 SIH's quadrotor (1 kg, SIH_KDV 1.0,
    thrust-to-weight 2)."""

    hover_thrust: float = 0.5  # normalised thrust at hover (PX4 MPC_THR_HOVER)
    thrust_max: float = 1.0
    tau_thrust: float = 0.03  # s, motor/ESC response
    tau_att: float = 0.08  # s, closed attitude loop, roll and pitch
    tau_yaw_rate: float = 0.06  # s, closed yaw-rate loop
    yaw_rate_max: float = math.radians(200.0)  # rad/s (PX4 MC_YAWRATE_MAX)
    yaw_accel_max: float | None = None  # rad/s², yaw torque / inertia (None: unbounded)
    tilt_max: float = math.radians(50.0)  # rad, physical limit of the attitude loop
    drag_xy: float = 1.0  # 1/s, linear drag per unit mass, horizontal (SIH_KDV / mass)
    drag_z: float = 1.0  # 1/s, vertical
    battery_mah: float = 5000.0
    current_hover_a: float = 14.0  # A at hover; I = I_avionics + I_hover (u / u_hover)^1.5
    current_avionics_a: float = 0.6


@dataclass(slots=True)
class QuadState:
    """Physical state in local NED; angles in radians, thrust normalised."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    ax: float = 0.0
    ay: float = 0.0
    az: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0
    yaw_rate: float = 0.0
    thrust: float = 0.0
    on_ground: bool = True


class Quadrotor:
    """The airframe: ``step(dt, ...)`` advances the state by one fixed step."""

    def __init__(self, params: QuadParams | None = None, dt: float = 1.0 / 250.0) -> None:
        self.params = params or QuadParams()
        self.state = QuadState()
        self.dt = dt
        p = self.params
        self._a_thr = 1.0 - math.exp(-dt / p.tau_thrust)
        self._a_att = 1.0 - math.exp(-dt / p.tau_att)
        self.set_yaw_loop(p.tau_yaw_rate, p.yaw_accel_max)
        self._thrust_gain = GRAVITY / p.hover_thrust
        self.ext_accel = (0.0, 0.0, 0.0)  # external acceleration (NED, m/s^2): a shove

    def set_yaw_loop(self, tau: float, accel_max: float | None) -> None:
        """The yaw-rate loop's time constant (s) and the yaw acceleration bound (rad/s²)."""
        self.params.tau_yaw_rate, self.params.yaw_accel_max = tau, accel_max
        self._a_yaw = 1.0 - math.exp(-self.dt / tau)

    def step(
        self,
        roll_cmd: float,
        pitch_cmd: float,
        yaw_rate_cmd: float,
        thrust_cmd: float,
        wind_n: float = 0.0,
        wind_e: float = 0.0,
        wind_d: float = 0.0,
    ) -> None:
        """Advance one step of ``self.dt`` with roll/pitch angle, yaw-rate and thrust commands
        and the wind (NED, m/s)."""
        s = self.state
        p = self.params
        dt = self.dt
        tilt = p.tilt_max
        roll_cmd = -tilt if roll_cmd < -tilt else (tilt if roll_cmd > tilt else roll_cmd)
        pitch_cmd = -tilt if pitch_cmd < -tilt else (tilt if pitch_cmd > tilt else pitch_cmd)
        if thrust_cmd < 0.0 or thrust_cmd != thrust_cmd:
            thrust_cmd = 0.0
        elif thrust_cmd > p.thrust_max:
            thrust_cmd = p.thrust_max

        # first-order actuation
        d_roll = self._a_att * (roll_cmd - s.roll)
        d_pitch = self._a_att * (pitch_cmd - s.pitch)
        lim = p.yaw_rate_max
        yr_cmd = -lim if yaw_rate_cmd < -lim else (lim if yaw_rate_cmd > lim else yaw_rate_cmd)
        if yr_cmd != yr_cmd:
            yr_cmd = 0.0
        d_yaw_rate = self._a_yaw * (yr_cmd - s.yaw_rate)
        if p.yaw_accel_max is not None:
            top = p.yaw_accel_max * dt
            d_yaw_rate = -top if d_yaw_rate < -top else (top if d_yaw_rate > top else d_yaw_rate)
        s.yaw_rate += d_yaw_rate
        s.roll += d_roll
        s.pitch += d_pitch
        s.yaw = wrap_pi(s.yaw + s.yaw_rate * dt)
        s.roll_rate = d_roll / dt
        s.pitch_rate = d_pitch / dt
        s.thrust += self._a_thr * (thrust_cmd - s.thrust)

        cr, sr = math.cos(s.roll), math.sin(s.roll)
        cp, sp = math.cos(s.pitch), math.sin(s.pitch)
        cy, sy = math.cos(s.yaw), math.sin(s.yaw)
        b3x = cy * sp * cr + sy * sr
        b3y = sy * sp * cr - cy * sr
        b3z = cp * cr
        t = s.thrust * self._thrust_gain
        en, ee, ed = self.ext_accel
        ax = -t * b3x - p.drag_xy * (s.vx - wind_n) + en
        ay = -t * b3y - p.drag_xy * (s.vy - wind_e) + ee
        az = GRAVITY - t * b3z - p.drag_z * (s.vz - wind_d) + ed

        vx = s.vx + ax * dt
        vy = s.vy + ay * dt
        vz = s.vz + az * dt
        z = s.z + vz * dt
        if z >= 0.0:
            # ground contact bears the weight: no penetration, no sliding, levelled
            z = 0.0
            vx = vy = vz = 0.0
            ax = ay = az = 0.0
            s.on_ground = True
            s.roll = s.pitch = 0.0
            s.roll_rate = s.pitch_rate = s.yaw_rate = 0.0
        else:
            s.on_ground = False
            s.x += vx * dt
            s.y += vy * dt
        s.z = z
        s.vx, s.vy, s.vz = vx, vy, vz
        s.ax, s.ay, s.az = ax, ay, az

    def current_a(self, armed: bool) -> float:
        """Battery current (A): avionics plus rotor power ~ thrust^1.5 (momentum theory)."""
        p = self.params
        if not armed:
            return p.current_avionics_a
        ratio = max(self.state.thrust, 0.05) / p.hover_thrust
        return p.current_avionics_a + p.current_hover_a * ratio**1.5
