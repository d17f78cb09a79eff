"""Evaluation of a result: limits, visits (task timing), unreachable task specs."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning.mission import Limits, Mission
from planning.specs import MissionSpec
from planning.stl.exact import ExactEvaluator
from planning.stl.formula import Always, InBox, PlaneBand, conjunction
from planning.stl.signals import Interval
from planning.trajectory import TaskVisit

log = logging.getLogger(__name__)


# ---- evaluation of a result ---------------------------------------------------------------------

LIMIT_TOLERANCE = 1e-6  # m/s, m/s²: IPOPT bounds are honoured, re-integration adds round-off


@dataclass
class LimitCheck:
    """Peak |v|, |a| per axis of one drone against its limits (eq. 5 bounds)."""

    vehicle_id: str
    max_speed: tuple[float, float, float]  # max_k |v_k^(j)|
    max_accel: tuple[float, float, float]
    velocity_ok: bool
    acceleration_ok: bool

    @property
    def ok(self) -> bool:
        return self.velocity_ok and self.acceleration_ok


def check_limits(vehicle_id: str, v: np.ndarray, a: np.ndarray, limits: Limits) -> LimitCheck:
    """Every sample within [v̲, v̄] and [a̲, ā] per axis (up to LIMIT_TOLERANCE)."""
    tol = LIMIT_TOLERANCE
    vel_ok = bool(np.all(v >= limits.velocity.lo - tol) and np.all(v <= limits.velocity.hi + tol))
    acc_ok = bool(np.all(a >= limits.acceleration.lo - tol)
                  and np.all(a <= limits.acceleration.hi + tol))
    return LimitCheck(
        vehicle_id,
        tuple(float(x) for x in np.abs(v).max(axis=0)),  # type: ignore[arg-type]
        tuple(float(x) for x in np.abs(a).max(axis=0)),  # type: ignore[arg-type]
        vel_ok, acc_ok,
    )


def _arrival(inside: np.ndarray, k: int) -> int:
    """First sample of the run of positive ``inside`` values that contains k."""
    while k > 0 and inside[k - 1] > 0:
        k -= 1
    return k


def visits_from_solution(
    mission: Mission, spec: MissionSpec, positions: Mapping[str, np.ndarray], t0: float = 0.0
) -> dict[str, list[TaskVisit]]:
    """Who did each task and when, read off the trajectories with the exact semantics.

    For target q and capable drone d the window robustness r_d(k) = ρ(□_[0,n] p_d ∈ box_q, t_k),
    k ∈ [0, N − n]; the (d, k) with the largest r is the visit (the ◇ ⋁ witness of eq. 3e), its
    window [t_k, t_k + T_ins] the dwell; blade sides likewise with coverage ∧ band (eq. 3f). The
    STL optimum may differ from the MILP's assignment (paper §5.2).
    """
    signals = spec.signals(positions)
    ev = ExactEvaluator(signals)
    n_max = spec.steps
    ts = mission.ts
    out: dict[str, list[TaskVisit]] = {vid: [] for vid in spec.vehicles}
    wanted = set(spec.tasks)

    def best(formulas: dict[str, Any], inside: dict[str, Any], n: int) -> tuple[str, int, float]:
        choice = ("", 0, -np.inf)
        hi = max(n_max - n, 0)
        for vid, phi in formulas.items():
            r = ev.values(phi, 0, hi)
            k = int(np.argmax(r))
            if r[k] > choice[2]:
                choice = (vid, k, float(r[k]))
        vid, k, _ = choice
        arrival = _arrival(ev.values(inside[vid], 0, n_max), k)
        return vid, k, arrival * ts

    for target in mission.targets:
        if target.id not in wanted:
            continue
        n = int(round(target.dwell / ts))
        capable = [d for d in spec.vehicles if mission.vehicle(d).can_serve(target.requires)]
        if not capable:
            continue
        inside = {d: InBox(d, target.min, target.max) for d in capable}
        formulas = {d: Always(inside[d], Interval(0, n)) for d in capable}
        vid, k, arrival = best(formulas, inside, n)
        out[vid].append(TaskVisit(target.id, "target", t0 + arrival, t0 + k * ts,
                                  t0 + (k + n) * ts))
    for blade in mission.blades:
        sides = [s for s in blade.sides if blade.id in wanted or s.id in wanted]
        if not sides:
            continue
        n = int(round(blade.sweep_time / ts))
        lower, upper = blade.band
        capable = [d for d in spec.vehicles if mission.vehicle(d).can_serve(blade.requires)]
        if not capable:
            continue
        for side in sides:
            inside = {d: conjunction(InBox(d, side.coverage.min, side.coverage.max),
                                     PlaneBand(d, side.surface_point, side.normal, lower, upper))
                      for d in capable}
            formulas = {d: Always(inside[d], Interval(0, n)) for d in capable}
            vid, k, arrival = best(formulas, inside, n)
            out[vid].append(TaskVisit(blade.id, "blade", t0 + arrival, t0 + k * ts,
                                      t0 + (k + n) * ts, side_id=side.id))
    for visits in out.values():
        visits.sort(key=lambda v: v.start)
    return out


# ---- the whole pipeline -------------------------------------------------------------------------


def unreachable_specs(mission: Mission) -> dict[str, str]:
    """Task sub-specs that no plan can meet, with the reason: every capable drone needs longer
    than T_N − T_hm to fly from its start to the task, serve it (T_ins / the sweep) and fly
    home, even directly at its limits (rest-to-rest primitives, a lower bound on any route
    through the task). Empty when this bound proves nothing."""
    from planning.primitives import flight_time

    t_max = mission.horizon - mission.timing.home_hold
    out: dict[str, str] = {}
    units: list[tuple[str, Sequence[str], np.ndarray, np.ndarray, float]] = [
        (f"tr.{t.id}", t.requires, t.center, t.center, t.dwell) for t in mission.targets]
    for b in mission.blades:
        for side in b.sides:
            units.append((f"bla.{side.id}", b.requires, np.asarray(side.leading_edge, float),
                          np.asarray(side.rotor_shaft, float), b.sweep_time))
    for name, requires, entry, exit_point, duration in units:
        best = np.inf
        for v in mission.vehicles:
            if not v.can_serve(requires):
                continue
            start = np.asarray(v.start, float)
            serve = max(duration, flight_time(entry, exit_point, v.limits))
            best = min(best, flight_time(start, entry, v.limits) + serve
                       + flight_time(exit_point, start, v.limits))
        if best > t_max:
            out[name] = (f"needs at least {best:.1f} s (from a start, served and home again at "
                         f"the drones' limits), T_N − T_hm = {t_max:.1f} s")
    return out


ProgressCallback = Callable[[str, dict[str, Any]], None]


def _weights_differ(mission: Mission) -> bool:
    w = mission.weights
    return w is not None and len({w.ws, w.obs, w.dis, w.tr, w.bla, w.hm}) > 1


