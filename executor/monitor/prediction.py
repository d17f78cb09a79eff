"""Forecasts for the monitor: will a drone's remaining sub-specifications still hold at its
current lag.

Lag. Multirotors fly the plan late: drag no setpoint pays for leaves a steady along-track error
of about speed × τ (real PX4: τ ≈ 0.5 s). The best-fit lag of the flown samples (t_i, p_i) of
the last window behind the reference p* is

    τ̂ = argmin_τ  Σ_i ‖p_i − p*(t_i − τ)‖²,   τ on a grid of ``step`` in [−τ_max/4, τ_max],

and the flown path from now on is forecast as the reference delayed by τ̂ plus the residual
r = p(t_now) − p*(t_now − τ̂), which decays with time constant T_r (the controller removes
offsets, not the lag): p̂(t) = p*(t − τ̂) + r·exp(−(t − t_now)/T_r).

Robustness. On the mission grid, the flown samples so far followed by the forecast give p̂_k,
k = 0..N, and the EXACT robustness of each remaining sub-specification of the drone (paper
eq. 3e, 3f, 3c with the semantics of :mod:`planning.specs`):

    target / blade side u:  ρ_u = max_{k ≤ N − n_u} min_{k ≤ j ≤ k + n_u} r_u(p̂_j)
    home:                   ρ_hm = min_{N − n_hm ≤ j ≤ N} r_home(p̂_j)

with r(p) the signed margin of the region (box: min_axis min(p − lo, hi − p); side: also
min(d − (Γ − ε), (Γ + ε) − d), d = n·(p − s)). A replan is worth it when ρ < 0 for the forecast
while the reference itself has ρ > 0.

(How long a replan takes — the splice time and deadline — is the replanner's one latency model,
:class:`planning.replan.LatencyModel`.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from planning.replan import TaskUnit
from planning.trajectory import VehicleTrajectory


def _interp_rows(ref: VehicleTrajectory, times: np.ndarray) -> np.ndarray:
    tt = np.clip(times, ref.t[0], ref.t[-1])
    return np.column_stack([np.interp(tt, ref.t, ref.p[:, j]) for j in range(3)])


def best_lag(t: np.ndarray, p: np.ndarray, ref: VehicleTrajectory, *, max_lag: float = 2.0,
             step: float = 0.025) -> tuple[float, float]:
    """(τ̂, rms residual m) of samples ``p`` at times ``t`` behind ``ref`` (see the module)."""
    t = np.asarray(t, float)
    p = np.asarray(p, float)
    if len(t) < 2:
        return 0.0, math.inf
    lags = np.arange(-0.25 * max_lag, max_lag + 0.5 * step, step)
    best = (0.0, math.inf)
    for lag in lags:
        err = p - _interp_rows(ref, t - lag)
        rms = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
        if rms < best[1] - 1e-12:
            best = (float(lag), rms)
    return best


def forecast(ref: VehicleTrajectory, t_now: float, p_now: np.ndarray, lag: float,
             times: np.ndarray, residual_decay: float = 1.0) -> np.ndarray:
    """p̂ at ``times`` (≥ t_now): the reference delayed by ``lag`` plus the decaying residual."""
    times = np.asarray(times, float)
    base = _interp_rows(ref, times - lag)
    r = np.asarray(p_now, float) - _interp_rows(ref, np.array([t_now - lag]))[0]
    w = np.exp(-np.maximum(times - t_now, 0.0) / max(residual_decay, 1e-6))
    return base + w[:, None] * r[None, :]


def region_margin(unit: TaskUnit, p: np.ndarray) -> np.ndarray:
    """Signed margin r_u(p) (m) per sample: > 0 strictly inside the unit's region."""
    q = np.asarray(p, float).reshape(-1, 3)
    m = np.minimum(q - unit.lo, unit.hi - q).min(axis=1)
    if unit.normal is not None and unit.band is not None and unit.surface_point is not None:
        d = (q - unit.surface_point) @ unit.normal
        m = np.minimum(m, np.minimum(d - unit.band[0], unit.band[1] - d))
    return m


def box_margin(lo: np.ndarray, hi: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.asarray(p, float).reshape(-1, 3)
    return np.minimum(q - np.asarray(lo, float), np.asarray(hi, float) - q).min(axis=1)


def stay_robustness(margin: np.ndarray, n: int) -> float:
    """max_k min_{k..k+n} margin: ◇□_[0,n] over the whole array (−inf if too short)."""
    margin = np.asarray(margin, float)
    if len(margin) < n + 1:
        return -math.inf
    return float(sliding_window_view(margin, n + 1).min(axis=1).max())


@dataclass(frozen=True)
class SpecForecast:
    """A sub-specification of one drone, planned and forecast."""

    name: str  # e.g. "tr.T3", "bla.B1_east", "hm.uav3"
    planned: float  # ρ of the reference
    predicted: float  # ρ of the flown-so-far + forecast path

    @property
    def at_risk(self) -> bool:
        return self.planned > 0 >= self.predicted


def forecast_specs(ref: VehicleTrajectory, flown: np.ndarray, k_now: int, lag: float,
                   units: Sequence[TaskUnit], home: tuple[np.ndarray, np.ndarray],
                   home_steps: int, ts: float, vehicle_id: str,
                   residual_decay: float = 1.0) -> list[SpecForecast]:
    """Planned and forecast ρ of each unit in ``units`` and of the home hold.

    ``ref`` is on the grid t_k = k·Ts, k = 0..N; ``flown`` (N+1, 3) holds the flown samples
    (nan where none); k_now is the last flown sample used.
    """
    n_total = len(ref.t)
    k_now = int(min(max(k_now, 0), n_total - 1))
    p_hat = np.array(ref.p, float, copy=True)
    past = np.asarray(flown[: k_now + 1], float)
    known = np.all(np.isfinite(past), axis=1)
    p_hat[: k_now + 1][known] = past[known]
    p_now = p_hat[k_now]
    if k_now + 1 < n_total:
        times = np.arange(k_now + 1, n_total) * ts
        p_hat[k_now + 1:] = forecast(ref, k_now * ts, p_now, lag, times, residual_decay)
    out = []
    for u in units:
        n = int(round(u.duration / ts))
        kind = "bla" if u.kind == "side" else "tr"
        out.append(SpecForecast(f"{kind}.{u.id}", stay_robustness(region_margin(u, ref.p), n),
                                stay_robustness(region_margin(u, p_hat), n)))
    lo, hi = home
    hold = min(home_steps, n_total - 1)
    planned = float(box_margin(lo, hi, ref.p[n_total - 1 - hold:]).min())
    predicted = float(box_margin(lo, hi, p_hat[n_total - 1 - hold:]).min())
    out.append(SpecForecast(f"hm.{vehicle_id}", planned, predicted))
    return out
