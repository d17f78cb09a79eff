"""The position estimate the autopilot flies on: truth plus estimator error.

Real PX4 (EKF2 on GPS) does not know where it is to better than a few decimetres: hovering at
a fixed setpoint, its reported LOCAL_POSITION_NED wanders 0.3–0.4 m (median) from the setpoint
at 0.25–0.33 m/s (measured on PX4 SIH), and the controller follows the *estimate*,
so the airframe wanders too. After touchdown the estimate drifts up to 1.2 m vertically and
0.3 m sideways while the vehicle sits still.

Model (per horizontal axis, vertical scaled by ``vertical_scale``), a second-order
Gauss–Markov error: the velocity error ``e_v`` is an Ornstein–Uhlenbeck process
(standard deviation ``sigma_v``, correlation time ``tau_v``) and the position error integrates
it with a leak ``tau_p``:

    de_v = -e_v / tau_v dt + sigma_v sqrt(2 / tau_v) dW
    de_p = (e_v - e_p / tau_p) dt

so the estimate is consistent (its velocity is the derivative of its position) and bounded.
The heading estimate carries a small error of its own (Ornstein–Uhlenbeck, ``sigma_yaw``,
``tau_yaw``): real PX4 tracked a turning plan with yaw-rate feed-forward to 0.4° (median), not
to zero.
The estimate reported and used by the controller is p + e_p, v + e_v (+ b, below). The
landing drift is a
bias that, once the land detector says landed, moves towards a random offset (|vertical| in
[0.4, 1.2] m, |horizontal| <= 0.3 m) with time constant ``drift_tau`` and decays again in the
air. The autopilot steps the error as airborne only while the airframe flies (off the ground
and not landed): on the ground the velocity error settles, so a vehicle that touched down
before its land detector fired, or is spooling up, does not chase a wandering estimate; and
PX4's takeoff check leaves the drift out (it moves the estimate, never the vehicle).
Deterministic for a given seed.

Velocity bias (realism feature ``velocity_bias``, off by default): real PX4 SIH's estimate is
*not* consistent. Its position estimate follows the truth (within a few cm/s of the GNSS
velocity) while the velocity it reports and flies on reads 0.3–0.45 m/s off for seconds at
a time; its position loop then holds the *estimate* b/K_p off the setpoint, where the wander
above moves the airframe and leaves the estimate on the setpoint. With the feature, a
horizontal bias b (Ornstein–Uhlenbeck, ``sigma_b``, ``tau_b``; airborne only, settling on
the ground as the EKF sees the vehicle at rest) is added to the velocity estimate alone.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass


@dataclass(frozen=True)
class WanderParams:
    sigma_v: float = 0.33  # m/s, velocity error standard deviation (horizontal)
    tau_v: float = 1.5  # s
    tau_p: float = 4.0  # s
    vertical_scale: float = 0.35
    drift_tau: float = 6.0  # s, landing drift time constant
    drift_z_max: float = 1.2  # m
    drift_z_min: float = 0.4  # m
    drift_xy_max: float = 0.3  # m
    sigma_yaw: float = 0.01  # rad, heading estimate error (Ornstein-Uhlenbeck)
    tau_yaw: float = 0.3  # s
    sigma_b: float = 0.35  # m/s, velocity-only bias (feature velocity_bias), horizontal
    tau_b: float = 3.0  # s


_ZERO3 = (0.0, 0.0, 0.0)


class EstimatorError:
    """Error of the estimate relative to the truth (NED), advanced by ``step``."""

    def __init__(self, seed: int, params: WanderParams | None = None, wander: bool = True,
                 landing_drift: bool = True, velocity_bias: bool = False) -> None:
        self.p = params or WanderParams()
        self.rng = random.Random(f"estimator-{seed}")
        self.wander = wander
        self.landing_drift = landing_drift
        self.velocity_bias = velocity_bias
        self.vb = [0.0, 0.0]
        self._vb_rng = random.Random(f"velocity-bias-{seed}")  # the wander's stream unchanged
        self.ep = [0.0, 0.0, 0.0]
        self.ev = [0.0, 0.0, 0.0]
        self.bias = [0.0, 0.0, 0.0]
        self.eyaw = 0.0
        self._bias_target: list[float] | None = None

    @property
    def active(self) -> bool:
        return self.wander or self.landing_drift or self.velocity_bias

    def on_landed(self) -> None:
        """Choose the offset the estimate drifts to while the vehicle sits on the ground."""
        if not self.landing_drift:
            return
        p = self.p
        r = self.rng
        z = r.uniform(p.drift_z_min, p.drift_z_max) * (1 if r.random() < 0.5 else -1)
        a = r.uniform(0.0, 2.0 * math.pi)
        h = r.uniform(0.3 * p.drift_xy_max, p.drift_xy_max)
        self._bias_target = [self.bias[0] + h * math.cos(a), self.bias[1] + h * math.sin(a),
                             z]

    def on_takeoff(self) -> None:
        self._bias_target = None

    _coef_dt = math.nan  # the dt of _coef (none yet)
    _coef: tuple[float, ...] = ()

    def _coefficients(self, dt: float) -> tuple[float, ...]:
        """The step's constant factors for ``dt`` (computed once: dt does not change), each
        formed by the same operations as the step's expressions (``k * 1.0`` included)."""
        p = self.p
        a = math.exp(-dt / p.tau_v)
        k = p.sigma_v * math.sqrt(1.0 - a * a)
        ay = math.exp(-dt / p.tau_yaw)
        ab = math.exp(-dt / p.tau_b)
        self._coef_dt = dt
        self._coef = (a, k * 1.0, k * p.vertical_scale, math.exp(-dt / 0.5), ay,
                      p.sigma_yaw * math.sqrt(1.0 - ay * ay), ab,
                      p.sigma_b * math.sqrt(1.0 - ab * ab), 1.0 - math.exp(-dt / p.drift_tau))
        return self._coef

    def step(self, dt: float, airborne: bool, at_rest: bool = False) -> None:
        """``airborne``: not landed (the land detector's view); ``at_rest``: the airframe sits
        on the ground (touched down before the land detector fired, or spooling up): the
        velocity error settles as on the ground (the random stream is drawn all the same, so
        a seed flies the same wander)."""
        coef = self._coef if dt == self._coef_dt else self._coefficients(dt)
        a, k_xy, k_z, rest, ay, k_yaw, ab, k_b, g_drift = coef
        tau_p = self.p.tau_p
        ev, ep = self.ev, self.ep
        if self.wander and airborne:
            gauss = self.rng.gauss
            for i, k in ((0, k_xy), (1, k_xy), (2, k_z)):
                g = gauss(0.0, 1.0)
                ev[i] = ev[i] * rest if at_rest else a * ev[i] + k * g
                ep[i] += (ev[i] - ep[i] / tau_p) * dt
            self.eyaw = ay * self.eyaw + k_yaw * gauss(0.0, 1.0)
        elif self.wander:
            # on the ground the velocity error settles (the EKF sees the vehicle at rest)
            for i in range(3):
                ev[i] *= rest
                ep[i] += (ev[i] - ep[i] / tau_p) * dt
        if self.velocity_bias:
            if airborne and not at_rest:
                gauss = self._vb_rng.gauss
                self.vb = [ab * b + k_b * gauss(0.0, 1.0) for b in self.vb]
            else:
                self.vb = [b * rest for b in self.vb]
        if self.landing_drift:
            target = self._bias_target if (self._bias_target is not None and not airborne) \
                else _ZERO3
            bias = self.bias
            for i in range(3):
                bias[i] += g_drift * (target[i] - bias[i])

    def position(self) -> tuple[float, float, float]:
        return (self.ep[0] + self.bias[0], self.ep[1] + self.bias[1], self.ep[2] + self.bias[2])

    def velocity(self) -> tuple[float, float, float]:
        return (self.ev[0] + self.vb[0], self.ev[1] + self.vb[1], self.ev[2])

    def yaw(self) -> float:
        return self.eyaw


class EstimatedState:
    """What the autopilot believes: the true state with the estimator error added to position
    and velocity (a light view passed to the controllers instead of the truth)."""

    __slots__ = ("x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "roll", "pitch", "yaw",
                 "roll_rate", "pitch_rate", "yaw_rate", "thrust", "on_ground")

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0.0)
        self.on_ground = True

    def update(self, truth, err: EstimatorError | None) -> EstimatedState:
        t = truth
        if err is None:
            ex = ey = ez = evx = evy = evz = eyaw = 0.0
        else:
            ex, ey, ez = err.position()
            evx, evy, evz = err.velocity()
            eyaw = err.yaw()
        self.x, self.y, self.z = t.x + ex, t.y + ey, t.z + ez
        self.vx, self.vy, self.vz = t.vx + evx, t.vy + evy, t.vz + evz
        self.ax, self.ay, self.az = t.ax, t.ay, t.az
        yaw = t.yaw + eyaw
        if yaw > math.pi:
            yaw -= 2.0 * math.pi
        elif yaw <= -math.pi:
            yaw += 2.0 * math.pi
        self.roll, self.pitch, self.yaw = t.roll, t.pitch, yaw
        self.roll_rate, self.pitch_rate, self.yaw_rate = t.roll_rate, t.pitch_rate, t.yaw_rate
        self.thrust, self.on_ground = t.thrust, t.on_ground
        return self
