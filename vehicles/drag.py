"""Online drag feed-forward: estimate k (1/s) so that the acceleration setpoint ``a + k·v``
pays for the airframe's drag, per vehicle.

Why (measured on PX4 SIH): a multirotor with linear drag ``v̇ = u − k_d·v`` under
PX4's cascade (position P ``K_p`` → velocity PID ``K_v``, ``K_i`` with acceleration
feed-forward) must make the acceleration ``k_d·v`` out of tracking errors when the setpoint
does not ask for it: at cruise the position error settles near ``k_d·v/(K_p·K_v)``, a lag of
``k_d/(K_p·K_v)`` seconds (≈ 0.58 s for SIH's k_d = 1, PX4's K_p = 0.95, K_v = 1.8). With the
feed-forward ``a + k̂·v`` the error is driven by ``(k_d − k̂)·v`` instead, so the lag vanishes
at ``k̂ = k_d``.

Estimator (model-free: no gains or mass needed). Each telemetry sample gives the plan's
position and velocity at the sample's time, ``p*`` and ``v*``, and the flown position ``p``.
The residual lag τ is the least-squares fit of ``e = p* − p ≈ τ·v*`` over a sliding
exponential window of ``window`` seconds:

    S_ev ← λ·S_ev + Δt·(ẽ·v*),   S_vv ← λ·S_vv + Δt·|v*|²,   τ = S_ev / S_vv,   λ = e^(−Δt/window)

and k follows τ with an integral law, bounded in value and in rate:

    k ← clip(k + clip(γ·τ·Δt, ±r_max·Δt), k_min, k_max).

A positive τ (flying behind the plan) raises k, a negative one lowers it; the fixed point is
τ = 0. Robustness: samples where the plan moves slower than ``min_speed`` are not used (hover
wander, 0.3–0.4 m at 0.3 m/s on PX4, says nothing about drag), the along-track error is clipped
to ``±max_error`` (a gust or a replan is not drag), the window averages the estimator's wander,
and the law is slow (γ = 0.25 /s² by default: a time constant of several seconds at cruise)
so that noise moves k little. Linear in ``v``, so it works in any frame (mission ENU or the
vehicle's NED) as long as ``update`` and ``apply`` use the same one.

Bounds. k is a drag coefficient per unit mass, k = c/m (1/s): PX4 SIH's airframe has
``SIH_KDV`` 1.0 N/(m/s) on ``SIH_MASS`` 1.0 kg, k = 1.0 /s; real multirotors' rotor drag is a
few tenths per second (blade flapping and induced drag, roughly 0.2–0.6 /s for 0.5–2 kg
quadrotors). So k stays in [:data:`PHYSICAL_K_MIN`, :data:`PHYSICAL_K_MAX`] = [0.1, 2.0] /s —
twice SIH at the top, below any airframe at the bottom: a collapse to 0.0004 /s (seen after a
shove pulled a vehicle back along its track) is no airframe. A vehicle started below the floor
(the mission sets no feed-forward: k0 = 0) may stay there, and one started above the top (the
mission knows a draggier airframe) may too: k stays in [min(k0, 0.1), max(k0, 2.0)].

Freezing. While the vehicle is pushed off its plan, replanned or recovered, its track error is
the disturbance's, not drag: :meth:`DragEstimator.freeze` stops the adaptation (k is held, no
sample is used) and keeps the reason (:attr:`DragEstimator.frozen_reason`, in
:class:`DragEstimate` for the log); :meth:`DragEstimator.thaw` resumes with a fresh window.

Cost: :meth:`DragEstimator.update` ~10 µs (once per telemetry sample), :meth:`apply_row` one
multiply-add on three numbers (once per setpoint tick).
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

PHYSICAL_K_MIN = 0.1  # 1/s: below any multirotor's rotor drag
PHYSICAL_K_MAX = 2.0  # 1/s: twice PX4 SIH's SIH_KDV / SIH_MASS = 1.0; real airframes have less
DEFAULT_K_MAX = PHYSICAL_K_MAX


@dataclass(frozen=True)
class DragEstimate:
    """A snapshot for logs: ``k`` (1/s), residual ``lag`` (s; nan without recent motion),
    and how many samples moved k so far."""

    k: float
    lag: float
    samples: int
    frozen: str | None = None  # why the adaptation is held (None: adapting)


class DragEstimator:
    """Per-vehicle online estimate of the drag feed-forward coefficient (see module docstring).

    ``k0``: the starting value (the mission's ``drag_feedforward``, K2; 0 when None).
    ``k_min`` (default: min(k0, :data:`PHYSICAL_K_MIN`)) and ``k_max`` (default:
    max(k0, :data:`PHYSICAL_K_MAX`): a mission that says its airframe drags more is believed)
    bound k. Thread-safe:
    ``update`` may run in the telemetry thread while ``apply_row`` runs in the setpoint
    streamer, ``freeze``/``thaw`` in the monitor's.
    """

    def __init__(self, k0: float | None = None, *, k_min: float | None = None,
                 k_max: float | None = None, gain: float = 0.25, window: float = 2.0,
                 min_speed: float = 0.3, max_rate: float = 0.25, max_error: float = 0.75,
                 adapt: bool = True) -> None:
        k_start = 0.0 if k0 is None else float(k0)
        if k_min is None:
            k_min = min(k_start, PHYSICAL_K_MIN) if math.isfinite(k_start) else 0.0
        if k_max is None:
            k_max = max(k_start, PHYSICAL_K_MAX) if math.isfinite(k_start) else PHYSICAL_K_MAX
        if not (math.isfinite(k_min) and math.isfinite(k_max) and 0 <= k_min <= k_max):
            raise ValueError(f"drag bounds {k_min}..{k_max} are not 0 <= k_min <= k_max")
        if not math.isfinite(k_start) or k_start < 0:
            raise ValueError(f"drag feed-forward {k0!r} must be a finite k >= 0")
        for name, value in (("gain", gain), ("window", window), ("min_speed", min_speed),
                            ("max_rate", max_rate), ("max_error", max_error)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"drag estimator {name} must be > 0, not {value!r}")
        self.k_min, self.k_max = float(k_min), float(k_max)
        self.gain, self.window = float(gain), float(window)
        self.min_speed, self.max_rate, self.max_error = (float(min_speed), float(max_rate),
                                                         float(max_error))
        self.adapt = adapt
        self._k = min(max(k_start, self.k_min), self.k_max)
        self._s_ev = 0.0
        self._s_vv = 0.0
        self._t: float | None = None
        self._samples = 0
        self._frozen: str | None = None
        self._lock = threading.Lock()

    # ---- reading -------------------------------------------------------------------------
    @property
    def k(self) -> float:
        return self._k

    @property
    def lag(self) -> float:
        """The residual lag τ (s) over the recent window of motion; nan when there was none."""
        with self._lock:
            return self._lag()

    def _lag(self) -> float:
        # at least 0.5 s of motion at min_speed in the window
        if self._s_vv < 0.5 * self.min_speed ** 2:
            return math.nan
        return self._s_ev / self._s_vv

    def estimate(self) -> DragEstimate:
        with self._lock:
            return DragEstimate(self._k, self._lag(), self._samples, self._frozen)

    @property
    def frozen_reason(self) -> str | None:
        """Why the adaptation is held (:meth:`freeze`), None while it adapts."""
        return self._frozen

    def freeze(self, reason: str) -> None:
        """Hold k: no sample moves it until :meth:`thaw` (a disturbance, a replan, a recovery:
        the track error then is not drag). A second freeze replaces the reason."""
        text = str(reason).strip() or "frozen"
        with self._lock:
            was, self._frozen = self._frozen, text
            self._s_ev = self._s_vv = 0.0
            self._t = None
        if was != text:
            log.info("drag estimate frozen at k=%.3f /s: %s", self._k, text)

    def thaw(self) -> None:
        """Resume the adaptation with a fresh window (nothing from the frozen time counts)."""
        with self._lock:
            was, self._frozen = self._frozen, None
            self._s_ev = self._s_vv = 0.0
            self._t = None
        if was is not None:
            log.info("drag estimate thawed at k=%.3f /s (was frozen: %s)", self._k, was)

    def reset(self, k: float | None = None) -> None:
        """Forget the window (e.g. after a replan); optionally restart from ``k``."""
        with self._lock:
            if k is not None:
                self._k = min(max(float(k), self.k_min), self.k_max)
            self._s_ev = self._s_vv = 0.0
            self._t = None

    # ---- the two calls of the flight loop -------------------------------------------------
    def update(self, t: float, p_ref: np.ndarray, v_ref: np.ndarray, p: np.ndarray) -> float:
        """One telemetry sample at time ``t`` (s, any monotonic clock): the plan's position
        and velocity at ``t`` and the flown position. Returns k."""
        pr = np.asarray(p_ref, dtype=float)
        vr = np.asarray(v_ref, dtype=float)
        pf = np.asarray(p, dtype=float)
        with self._lock:
            if self._frozen is not None:
                return self._k
            last, self._t = self._t, float(t)
            if last is None:
                return self._k
            dt = float(t) - last
            if not (0.0 < dt <= 1.0) or not (np.all(np.isfinite(pr)) and np.all(np.isfinite(vr))
                                              and np.all(np.isfinite(pf))):
                return self._k  # a gap or a repeated sample: skip, start again from here
            decay = math.exp(-dt / self.window)
            self._s_ev *= decay
            self._s_vv *= decay
            v2 = float(vr @ vr)
            if v2 < self.min_speed ** 2:
                return self._k
            speed = math.sqrt(v2)
            e = pr - pf
            along = float(e @ vr) / speed
            along = min(max(along, -self.max_error), self.max_error)
            self._s_ev += dt * along * speed
            self._s_vv += dt * v2
            lag = self._lag()
            if self.adapt and math.isfinite(lag):
                step = self.gain * lag * dt
                limit = self.max_rate * dt
                step = min(max(step, -limit), limit)
                self._k = min(max(self._k + step, self.k_min), self.k_max)
                self._samples += 1
            return self._k

    def apply(self, a_ref: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        """The acceleration setpoint with drag feed-forward: ``a + k·v``."""
        return np.asarray(a_ref, dtype=float) + self._k * np.asarray(v_ref, dtype=float)

    def apply_row(self, row: np.ndarray) -> np.ndarray:
        """A copy of a setpoint row ``[p(3) v(3) a(3) ψ (ψ̇)]`` with ``a += k·v``."""
        out = np.array(row, dtype=float)
        out[6:9] += self._k * out[3:6]
        return out
