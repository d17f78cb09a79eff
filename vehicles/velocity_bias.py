"""Velocity-estimate feed-forward: what a vehicle's velocity estimate says beyond its own
position estimate's motion, added to the velocity setpoint so that its position loop holds
the setpoint.

Why (measured on PX4 SIH, EKF2): the velocity an autopilot reports in LOCAL_POSITION_NED
(and flies on) is not always the derivative of the position it reports beside it. Hovering at
rest, PX4 SIH's position estimate followed its GNSS velocity to a few cm/s while its velocity
estimate read 0.3–0.45 m/s off, for seconds at a time (ArduCopter's EKF3: a few cm/s). Under a
cascade "position P → velocity loop with integral" the velocity loop makes the *estimate*
follow its setpoint, ``v̂ = v_sp = K_p·(p* − p̂) + v_ff``, while the position estimate moves
with the truth, ``dp̂/dt = v̂ − b`` with ``b`` that inconsistency; at rest the position settles
``b/K_p`` off the setpoint (0.37 m for 0.35 m/s at PX4's MPC_XY_P 0.95): the hover wander
the estimate shows on PX4, and a home-hold specification failed at the end of a flight.
With the feed-forward ``v_ff = v* + b̂`` the position loop settles at ``(b − b̂)/K_p``.

Where it acts: wherever the plan is not turning fast, weighted by

    w = r(|ψ̇*|),   r(x) = clip((x_off − x)/(x_off − x_on), 0, 1)

(1 up to ``yaw_rate_on`` 0.2 rad/s, 0 from ``yaw_rate_off`` 0.5 rad/s): the hovers, the dwells,
the home hold and straight flight. On real PX4 SIH the feed-forward sent through the blade-tip
turn (1 m/s at 60°/s) cost 20–75° of heading in 4 flights of 11 (none without it); and the
bias is there in straight flight too: on the final approach of one flight the velocity
estimate read −0.15 m/s north while the position estimate moved north at −0.92 m/s (its GNSS
−0.81) and the plan at −0.5, so the vehicle reached its home box 0.3 m outside it and failed
its home hold (the feed-forward then acted only below 0.5 m/s of plan speed). An optional
speed band (``speed_on``, ``speed_off``) fades it out with the plan's horizontal speed as well,
``w = r(|v*_h|) · r(|ψ̇*|)``. The drag feed-forward (:mod:`vehicles.drag`) owns what is left
of the along-track error: with the estimate consistent, that is the airframe's drag.

Estimate (model-free: no gains needed, in the vehicle's NED frame and on its own clock,
``time_boot_ms``, so link jitter does not enter): over the last ``window`` seconds of samples
``(t_i, p̂_i, v̂_i)``, the mean velocity estimate against the motion of the position estimate,

    b̂ = (Σ_i ½(v̂_i + v̂_{i+1})·(t_{i+1} − t_i) − (p̂_N − p̂_0)) / (t_N − t_0),

horizontal only (the vertical estimate is held by the barometer and rangefinder), clipped to
``max_bias`` in norm. Consistent estimates give b̂ = 0 to the trapezoid's error (a·Δt²/12 per
sample: < 1 mm/s at 20 Hz), so the feed-forward only acts where the estimator disagrees with
itself. A jump of the position estimate (an estimator reset: more than ``max_step`` beyond the
velocity's displacement between two samples), a gap longer than ``max_gap`` or a clock that
goes back starts the window again; until ``min_span`` seconds are in it, b̂ = 0.

Cost: :meth:`VelocityBiasEstimator.update` a few µs per position sample (receiver thread),
:meth:`apply_row` one add on two numbers per setpoint tick.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["VelocityBias", "VelocityBiasEstimator"]


@dataclass(frozen=True)
class VelocityBias:
    """A snapshot for logs: ``b`` the horizontal bias (north, east; m/s, the vehicle's NED),
    the ``span`` (s) of samples it is taken over, and how many estimator resets broke it."""

    north: float
    east: float
    span: float
    resets: int


class VelocityBiasEstimator:
    """Per-vehicle estimate of b = v̂ − dp̂/dt (see the module docstring). Thread-safe:
    ``update`` runs in the receiver thread, ``apply_row`` in the setpoint streamer."""

    def __init__(self, *, window: float = 1.0, min_span: float = 0.5, max_bias: float = 0.8,
                 max_step: float = 0.25, max_gap: float = 0.5, speed_on: float | None = None,
                 speed_off: float | None = None, yaw_rate_on: float = 0.2,
                 yaw_rate_off: float = 0.5) -> None:
        if (speed_on is None) != (speed_off is None):
            raise ValueError("velocity bias speed band needs both speed_on and speed_off")
        for name, value in (("window", window), ("min_span", min_span),
                            ("max_bias", max_bias), ("max_step", max_step),
                            ("max_gap", max_gap), ("speed_off", speed_off),
                            ("yaw_rate_off", yaw_rate_off)):
            if value is None:
                continue
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"velocity bias estimator {name} must be > 0, not {value!r}")
        if min_span > window:
            raise ValueError(f"velocity bias min_span {min_span} is longer than its window "
                             f"{window}")
        self.window, self.min_span, self.max_bias = float(window), float(min_span), float(max_bias)
        self.max_step, self.max_gap = float(max_step), float(max_gap)
        if speed_on is not None and not 0 <= speed_on < speed_off:
            raise ValueError("velocity bias weights need 0 <= speed_on < speed_off")
        if not 0 <= yaw_rate_on < yaw_rate_off:
            raise ValueError("velocity bias weights need 0 <= yaw_rate_on < yaw_rate_off")
        self.speed = None if speed_on is None else (float(speed_on), float(speed_off))
        self.yaw_rate = (float(yaw_rate_on), float(yaw_rate_off))
        # (t, x, y, vx, vy) and the running trapezoid integral of v at each sample
        self._samples: deque[tuple[float, float, float, float, float, float, float]] = deque()
        self._bias = (0.0, 0.0)
        self._span = 0.0
        self._resets = 0
        self._lock = threading.Lock()

    def estimate(self) -> VelocityBias:
        """b̂ (north, east m/s; 0 until the window spans ``min_span``) and its window."""
        with self._lock:
            return VelocityBias(self._bias[0], self._bias[1], self._span, self._resets)

    def _restart(self) -> None:
        self._samples.clear()
        self._bias = (0.0, 0.0)
        self._span = 0.0

    def update(self, t: float, x: float, y: float, vx: float, vy: float) -> tuple[float, float]:
        """One LOCAL_POSITION_NED sample: ``t`` its time_boot_ms in s, position and velocity
        north/east. Returns b̂ (north, east)."""
        values = (t, x, y, vx, vy)
        if not all(math.isfinite(v) for v in values):
            return self._bias
        with self._lock:
            s = self._samples
            if s:
                t0, x0, y0, vx0, vy0, ix0, iy0 = s[-1]
                dt = t - t0
                if dt <= 0.0:
                    if dt < 0.0:  # the vehicle rebooted, or another clock: start again
                        self._resets += 1
                        self._restart()
                        s.append((t, x, y, vx, vy, 0.0, 0.0))
                    return self._bias
                if dt > self.max_gap:
                    self._restart()
                    s.append((t, x, y, vx, vy, 0.0, 0.0))
                    return self._bias
                dix, diy = 0.5 * (vx0 + vx) * dt, 0.5 * (vy0 + vy) * dt
                if math.hypot(x - x0 - dix, y - y0 - diy) > self.max_step:
                    self._resets += 1  # the position estimate jumped (an estimator reset)
                    self._restart()
                    s.append((t, x, y, vx, vy, 0.0, 0.0))
                    return self._bias
                s.append((t, x, y, vx, vy, ix0 + dix, iy0 + diy))
            else:
                s.append((t, x, y, vx, vy, 0.0, 0.0))
                return self._bias
            while len(s) > 2 and t - s[1][0] >= self.window:
                s.popleft()
            first, last = s[0], s[-1]
            span = last[0] - first[0]
            self._span = span
            if span < self.min_span:
                self._bias = (0.0, 0.0)
                return self._bias
            bn = (last[5] - first[5] - (last[1] - first[1])) / span
            be = (last[6] - first[6] - (last[2] - first[2])) / span
            norm = math.hypot(bn, be)
            if norm > self.max_bias:
                bn, be = bn * self.max_bias / norm, be * self.max_bias / norm
            self._bias = (bn, be)
            return self._bias

    def weight(self, row: np.ndarray) -> float:
        """w of the module docstring for a setpoint row (its v and, if there, ψ̇)."""

        def ramp(x: float, band: tuple[float, float]) -> float:
            on, off = band
            return min(max((off - x) / (off - on), 0.0), 1.0)

        w = 1.0 if self.speed is None else ramp(math.hypot(float(row[3]), float(row[4])),
                                                 self.speed)
        if len(row) > 10 and w > 0.0:
            w *= ramp(abs(float(row[10])), self.yaw_rate)
        return w

    def apply_row(self, row: np.ndarray) -> np.ndarray:
        """A copy of a NED setpoint row ``[p(3) v(3) a(3) ψ (ψ̇)]`` with ``v_n, v_e += w·b̂``."""
        out = np.array(row, dtype=float)
        bn, be = self._bias
        if bn == 0.0 and be == 0.0:
            return out
        w = self.weight(out)
        out[3] += w * bn
        out[4] += w * be
        return out
