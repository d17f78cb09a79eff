"""Separation from the neighbours' statuses (the agent's own check of the paper's eq. 3c,
‖p_d(t) − p_d'(t)‖ ≥ Γ_dis, over a short horizon ahead).

Prediction, over τ ∈ [0, H] on the mission grid (τ = i·Ts):

* a neighbour n moves at **constant velocity** from its last status:
  p̂_n(t+τ) = p_n + v_n·(τ + a_n), a_n the age of that status (its sample time to now);
* this vehicle follows **its own plan** from where it is: p̂(t+τ) = p + (p*(t+τ) − p*(t)),
  p* the trajectory it flies (plan, splice or hold), p its measured position.

d_min = min_τ ‖p̂(t+τ) − p̂_n(t+τ)‖. A conflict is d_min < Γ_dis (which includes the
distance now, τ = 0). "The plan resolves it" when the plan alone keeps the distance: that is
exactly this test, since p̂ is the plan's motion, so a neighbour whose predicted path the plan
leaves in time is no conflict. Constant velocity over a short H (default 1 s) is the whole
model: it ignores the neighbour's acceleration (an error of ½‖a‖H², 0.5 m at 1 m/s² and
H = 1 s) and its plan, which it does not know.

The hold is a splice: brake along the reference velocity at a constant deceleration, then
stay (:func:`executor.flight.streamer.brake_rows`); the resume is a rest-to-rest line to the
point of the plan where the line ends (:func:`executor.flight.streamer.line_rows`), then the
plan from there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from executor.flight.streamer import ROW, brake_rows, line_rows, sample_rows
from planning.trajectory import VehicleTrajectory


@dataclass(frozen=True)
class Neighbour:
    """A neighbour's last status: mission ENU position and velocity at mission time ``t``."""

    vehicle: str
    t: float
    position: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class Threat:
    """The closest predicted approach to one neighbour: ``distance`` [m] ``after`` [s]."""

    vehicle: str
    distance: float
    after: float
    now: float  # the distance now [m]


def predict(own_p: np.ndarray, reference: VehicleTrajectory, t: float, nb: Neighbour,
            horizon: float, ts: float) -> Threat:
    """d_min over [0, ``horizon``] (module docstring) at mission time ``t``."""
    tau = np.arange(int(math.floor(horizon / ts + 1e-9)) + 1) * ts
    ref = sample_rows(reference, t + tau)[:, 0:3]
    own = np.asarray(own_p, float) + (ref - ref[0])
    age = max(0.0, t - nb.t) if math.isfinite(nb.t) else 0.0
    other = nb.position + np.outer(tau + age, nb.velocity)
    d = np.linalg.norm(own - other, axis=1)
    i = int(np.argmin(d))
    return Threat(nb.vehicle, float(d[i]), float(tau[i]),
                  float(np.linalg.norm(np.asarray(own_p, float) - nb.position)))


def rows_to_trajectory(vehicle: str, t0: float, rows: np.ndarray, ts: float
                       ) -> VehicleTrajectory:
    """Setpoint rows [p, v, a, ψ, ψ̇] at t0, t0 + Ts, ... as a trajectory."""
    t = t0 + np.arange(len(rows)) * ts
    return VehicleTrajectory(vehicle, t, rows[:, 0:3], rows[:, 3:6], rows[:, 6:9], rows[:, 9])


def hold_trajectory(vehicle: str, reference: VehicleTrajectory, t_s: float, decel: float,
                    ts: float, hold_for: float = 1.0) -> VehicleTrajectory:
    """From the reference at ``t_s`` to rest (constant ``decel`` along its velocity), then
    ``hold_for`` s at rest (held beyond its end by the streamer)."""
    row = sample_rows(reference, np.array([t_s]))[0]
    rows = brake_rows(row[0:3], row[3:6], float(row[9]), decel, ts)
    rest = np.repeat(rows[-1:], max(1, int(round(hold_for / ts))), axis=0)
    return rows_to_trajectory(vehicle, t_s, np.vstack([rows, rest]), ts)


def rejoin_trajectory(vehicle: str, at: np.ndarray, yaw: float, plan: VehicleTrajectory,
                      t_s: float, vmax: float, amax: float, ts: float) -> VehicleTrajectory:
    """From rest at ``at`` (heading ``yaw``) at ``t_s`` along a straight line back onto
    ``plan``: to p*(t_r), t_r = t_s + T the line's own duration (found by fixed-point
    iteration, which converges while ``vmax`` exceeds the plan's speed; ten rounds), then the
    plan's samples after t_r."""
    t_r = t_s
    line = np.zeros((1, ROW))
    for _ in range(10):
        goal = sample_rows(plan, np.array([t_r]))[0]
        line = line_rows(np.asarray(at, float), goal[0:3], yaw, float(goal[9]), vmax, amax, ts)
        t_r = t_s + (len(line) - 1) * ts
    head = rows_to_trajectory(vehicle, t_s, line, ts)
    after = plan.t > t_r + 1e-9
    if not after.any():
        return head
    return VehicleTrajectory(vehicle, np.concatenate([head.t, plan.t[after]]),
                             np.vstack([head.p, plan.p[after]]),
                             np.vstack([head.v, plan.v[after]]),
                             np.vstack([head.a, plan.a[after]]),
                             np.concatenate([head.yaw, plan.yaw[after]]))
