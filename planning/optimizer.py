"""STL trajectory optimisation (paper eq. 5, weighted eq. 6) seeded by the MILP (eq. 4).

For the planned drones d ∈ D and samples t_k = t_s + k·Ts, k = 0..N, the NLP is

    maximise_{p, v, a}   ρ̃_φ(p)  [− μ Σ_k ‖a_{k+1} − a_k‖²]   (or ^wρ̃_φ(w, p), eq. 6)
    s.t.   p_{k+1} = p_k + Ts v_k + Ts²/2 a_k,    v_{k+1} = v_k + Ts a_k     (ᵈS⁽ʲ⁾, exact
                                                        for a piecewise-constant acceleration)
           ᵈv̲⁽ʲ⁾ <= ᵈv_k⁽ʲ⁾ <= ᵈv̄⁽ʲ⁾,   ᵈa̲⁽ʲ⁾ <= ᵈa_k⁽ʲ⁾ <= ᵈā⁽ʲ⁾       (each drone's own limits,
                                                        asymmetric allowed)
           p_0, v_0 = the drones' initial states;  v_N = a_N = 0 (hovering at the end, optional);
           pinned samples (a₀ at a splice, a pinned prefix)
           ρ̃_φ(p) >= ζ                                                    (eq. 5's margin)

ρ̃ is the smooth robustness of :mod:`planning.stl.smooth` over the mission formula of
:mod:`planning.specs` (all of eq. 2), with one λ per level (``mission.planner.lambdas``: the
paper's λ = 10 for predicates and ⋀/⋁ inside a sub-spec, larger λ for the □/◇ windows and the
top conjunction — at λ = 10 everywhere the optimum of ρ̃ is −0.03 although the exact ρ is
0.42, and ρ̃ >= ζ = 0.2 has no solution; every level's soft-min / soft-max stays below the exact
min / max, so ρ̃ <= ρ whatever the λ). Formulation choices (measured, see ``bench/``):

* Eq. 5's constraint ρ̃ >= ζ. With the per-level λ the maximum of ρ̃ lies above ζ (0.33 on
  the paper's scenario), so the constraint is inactive at the optimum: the maximiser of ρ̃ with
  ρ̃ >= ζ *is* the solution of eq. 5 (the same KKT point, multiplier 0). It is therefore
  checked on the result (``Plan.stats["eq5"]``; a plan below ζ does not meet eq. 5 and says
  so). Passing it to IPOPT as well (``OptimizerOptions.margin_constraint``) reaches the same
  point in about twice the iterations (82 vs 39 measured: IPOPT starts infeasible w.r.t. it),
  so that is an option, not the default. The exact robustness is always evaluated.
* One MX graph of whole-vector operations (a few thousand nodes, whatever N): built in
  ~0.1 s, its gradient ~1.5 ms per evaluation. (An expanded SX graph of the same function:
  1.4 s to build, 6.7 ms per gradient.) p, v, a are all decision variables with the dynamics
  as sparse linear equalities (eliminating p and v makes the constraint Jacobian dense, and
  with p eliminated IPOPT needs 2–3x the iterations); p_0, v_0, v_N, a_N and pins are fixed
  through their bounds so initial states and limits change without rebuilding.
* IPOPT: L-BFGS Hessian, monotone barrier (21 iterations on the paper's scenario, adaptive
  31), MUMPS, stopping after 3 consecutive acceptable iterations; a plan that misses eq. 5 is
  solved again with the adaptive barrier (more robust on other missions). The termination is
  by tolerances and iteration counts — ``max_cpu_time`` is a last resort.
* Each task sub-spec (tr.q, bla.s) has an activation parameter and the task windows a
  "may start" mask: one built solver serves any subset of its tasks and a pinned prefix of
  virtual samples, so replanning and reassignment solvers are built once (at flight start)
  and cached per shape (:func:`get_optimizer`); other drones' trajectories are parameters too.

Entry points:

* :func:`plan_mission` — the whole pipeline (MILP → warm start → NLP → exact report) → ``Plan``.
* :class:`TrajectoryOptimizer` — one NLP for "these drones, these tasks, over this window, with
  these other drones fixed"; :meth:`TrajectoryOptimizer.solve` takes initial states, limits,
  pins, active tasks, fixed trajectories, a guess and a deadline. Replanning (one drone over
  [now, next task], relaxed limits) and attrition (survivors, remaining tasks) are built on it.
* :func:`warm_start` — the MILP routes flown with the primitives, resampled on the grid.
* :func:`unreachable_specs` — task sub-specs no plan can meet (a lower bound on their time).
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planning.assignment import Assignment, AssignmentError, MilpLimits, assign_tasks
from planning.heading import plan_heading
from planning.mission import Limits, Mission, Target, Vehicle
from planning.primitives import plan_motion
from planning.specs import MissionSpec, smooth_robustness_of
from planning.stl.exact import ExactEvaluator
from planning.stl.formula import Always, InBox, PlaneBand, conjunction
from planning.stl.signals import Interval
from planning.trajectory import Plan, TaskVisit, VehicleTrajectory

log = logging.getLogger(__name__)

INIT_MODES = ("milp", "straight", "hover")


# ---- warm start ---------------------------------------------------------------------------------


@dataclass
class StateGuess:
    """Sampled p, v, a (K, 3) of one drone on the mission grid."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


def _rollout(p0: np.ndarray, v0: np.ndarray, a: np.ndarray, ts: float) -> tuple[np.ndarray, ...]:
    """p, v (K, 3) from p_0, v_0 and a_0..a_{N-1} with the discrete dynamics of eq. 5."""
    n = len(a)
    p = np.empty((n + 1, 3))
    v = np.empty((n + 1, 3))
    p[0], v[0] = p0, v0
    for k in range(n):
        p[k + 1] = p[k] + ts * v[k] + 0.5 * ts * ts * a[k]
        v[k + 1] = v[k] + ts * a[k]
    return p, v


def _waypoint_segments(
    mission: Mission, vehicle: Vehicle, visits: Sequence[TaskVisit], origin: np.ndarray
) -> list[tuple[np.ndarray, float, float]]:
    """(goal point, minimum duration, hold after) legs of a route: fly, dwell/sweep, ..., home."""
    legs: list[tuple[np.ndarray, float, float]] = []
    blades = {b.id: b for b in mission.blades}
    targets = {t.id: t for t in mission.targets}
    side_count: dict[str, int] = {}
    for visit in visits:
        if visit.kind == "target":
            target: Target = targets[visit.task_id]
            legs.append((target.center, 0.0, target.dwell))
        else:
            blade = blades[visit.task_id]
            idx = [s.id for s in blade.sides].index(visit.side_id)
            k = side_count.get(blade.id, 0)
            side_count[blade.id] = k + 1
            # the k-th side of a visit is swept LE → RS when k is even (see blade_side_order)
            side = blade.sides[idx]
            forward = k % 2 == 0
            a, b = (side.leading_edge, side.rotor_shaft) if forward else (
                side.rotor_shaft, side.leading_edge)
            legs.append((np.asarray(a, float), 0.0, 0.0))
            legs.append((np.asarray(b, float), blade.sweep_time, 0.0))
    legs.append((np.asarray(vehicle.start, float), 0.0, 0.0))
    return legs


def _segment_hits_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Does the segment a → b pass through the box [lo, hi] (slab test)?"""
    d = b - a
    t0, t1 = 0.0, 1.0
    for j in range(3):
        if abs(d[j]) < 1e-12:
            if a[j] < lo[j] or a[j] > hi[j]:
                return False
            continue
        u, w = (lo[j] - a[j]) / d[j], (hi[j] - a[j]) / d[j]
        t0, t1 = max(t0, min(u, w)), min(t1, max(u, w))
        if t0 > t1:
            return False
    return True


def _detour(mission: Mission, a: np.ndarray, b: np.ndarray, clearance: float = 0.5
            ) -> list[np.ndarray]:
    """Via points that take a straight leg a → b around the obstacles it crosses (warm start
    only; the NLP enforces eq. 3b): one corner beside, below or above the first obstacle hit, or
    a U (out along an axis, across, back), the shortest whose legs are all free; none if the
    leg is free or nothing helps."""
    boxes = [(o.lo - clearance, o.hi + clearance) for o in mission.obstacles]
    ws = mission.world.workspace
    if not any(_segment_hits_box(a, b, lo, hi) for lo, hi in boxes):
        return []
    lo, hi = next((lo, hi) for lo, hi in boxes if _segment_hits_box(a, b, lo, hi))
    mid = 0.5 * (a + b)
    candidates: list[list[np.ndarray]] = []
    for j in range(3):
        for edge in (lo[j] - 0.01, hi[j] + 0.01):
            via = mid.copy()
            via[j] = edge
            candidates.append([via])  # one corner
            out, back = a.copy(), b.copy()
            out[j] = back[j] = edge
            candidates.append([out, back])  # out along axis j, across, back in
    best: tuple[float, list[np.ndarray]] | None = None
    for vias in candidates:
        points = [a, *vias, b]
        if not all(ws.contains(v, margin=0.1) for v in vias):
            continue
        if any(_segment_hits_box(p, q, l2, h2) for p, q in zip(points[:-1], points[1:],
                                                               strict=True)
               for l2, h2 in boxes):
            continue
        length = float(sum(np.linalg.norm(q - p) for p, q in zip(points[:-1], points[1:],
                                                                 strict=True)))
        if best is None or length < best[0]:
            best = (length, vias)
    return best[1] if best is not None else []


def route_guess(
    mission: Mission,
    vehicle: Vehicle,
    visits: Sequence[TaskVisit],
    steps: int,
    origin: Sequence[float] | None = None,
    v_origin: Sequence[float] = (0.0, 0.0, 0.0),
    t_offset: float = 0.0,
    limits: Limits | None = None,
    fit_within: float | None = None,
) -> StateGuess:
    """Fly a route with the primitives and resample it on t_k = k·Ts, k = 0..steps.

    Each target: fly to its box centre, hold T_ins. Each blade side: fly to its leading edge (or
    rotor shaft), sweep to the other extreme point in max(T_bla, fastest) at stand-off. Then home
    (the mission ``start``) and stay. ``t_offset`` delays the start. A route that ends after
    ``fit_within`` seconds is time-scaled to end then (its guess then exceeds the limits, which
    the NLP restores); otherwise a_k is the mean over [t_k, t_k+1].
    """
    ts = mission.ts
    lim = limits or vehicle.limits
    pos = np.asarray(origin if origin is not None else vehicle.start, dtype=float)
    vel = np.asarray(v_origin, dtype=float)
    # the route at nominal limits: breakpoints (time, primitive) of every leg and hold
    legs: list[tuple[float, Any]] = []
    t = t_offset
    for goal, min_duration, hold in _waypoint_segments(mission, vehicle, visits, pos):
        via = [] if min_duration else _detour(mission, pos, np.asarray(goal, float))
        for point in via:
            prim = plan_motion(pos, point, lim, v_start=vel)
            legs.append((t, prim))
            t += prim.duration
            pos, vel = point, np.zeros(3)
        prim = plan_motion(pos, goal, lim, duration=min_duration or None, v_start=vel)
        legs.append((t, prim))
        t += prim.duration + hold
        pos, vel = np.asarray(goal, float), np.zeros(3)
    t_end = t
    # a route longer than the window is flown faster (time scale s > 1, v·s, a·s²) so every
    # task keeps its place in the window; the NLP restores the limits
    scale = 1.0
    if fit_within is not None and t_end > fit_within > t_offset:
        scale = (t_end - t_offset) / (fit_within - t_offset)
    t_grid = t_offset + (np.arange(steps + 1) * ts - t_offset) * scale
    t_grid = np.maximum(t_grid, 0.0)
    first = np.asarray(origin if origin is not None else vehicle.start, dtype=float)
    p = np.repeat(first[None, :], steps + 1, axis=0)
    v = np.zeros((steps + 1, 3))
    a = np.zeros((steps + 1, 3))
    for start, prim in legs:
        end_p = np.array([ax.end[0] for ax in prim.axes])
        mask = (t_grid >= start) & (t_grid <= start + prim.duration)
        if np.any(mask):
            pp, vv, aa = prim.sample(t_grid[mask] - start)
            p[mask], v[mask], a[mask] = pp, vv * scale, aa * scale * scale
        after = t_grid > start + prim.duration
        p[after], v[after], a[after] = end_p, 0.0, 0.0
    if scale == 1.0:
        # a_k as the mean over [t_k, t_k+1] so the sampled v obeys the discrete dynamics
        a = np.zeros((steps + 1, 3))
        a[:-1] = np.diff(v, axis=0) / ts
    return StateGuess(p=p, v=v, a=a)


def hover_guess(position: Sequence[float], steps: int) -> StateGuess:
    p = np.repeat(np.asarray(position, float)[None, :], steps + 1, axis=0)
    return StateGuess(p=p, v=np.zeros_like(p), a=np.zeros_like(p))


def straight_guess(mission: Mission, vehicle: Vehicle, steps: int) -> StateGuess:
    """A generic seed (paper §5.2): straight out to the centroid of the drone's tasks and back."""
    points = [t.center for t in mission.targets if vehicle.can_serve(t.requires)]
    points += [np.asarray(s.leading_edge, float) for b in mission.blades
               if vehicle.can_serve(b.requires) for s in b.sides]
    if not points:
        return hover_guess(vehicle.start, steps)
    centroid = np.mean(points, axis=0)
    fake = [TaskVisit("centroid", "target", 0.0, 0.0, 0.0)]
    ts = mission.ts
    out = plan_motion(vehicle.start, centroid, vehicle.limits)
    back = plan_motion(centroid, vehicle.start, vehicle.limits)
    t_grid = np.arange(steps + 1) * ts
    p = np.repeat(np.asarray(vehicle.start, float)[None, :], steps + 1, axis=0)
    v = np.zeros_like(p)
    t_back = max(out.duration, mission.horizon - mission.timing.home_hold - back.duration)
    m1 = t_grid <= out.duration
    p[m1], v[m1], _ = out.sample(t_grid[m1])
    m2 = (t_grid > out.duration) & (t_grid < t_back)
    p[m2] = centroid
    m3 = t_grid >= t_back
    p[m3], v[m3], _ = back.sample(t_grid[m3] - t_back)
    del fake
    a = np.zeros_like(p)
    a[:-1] = np.diff(v, axis=0) / ts
    return StateGuess(p=p, v=v, a=a)


def warm_start(
    mission: Mission, assignment: Assignment, steps: int | None = None
) -> dict[str, StateGuess]:
    """The MILP routes flown with the primitives (paper §4.2, Fig. 6), on the mission grid."""
    n = mission.timing.steps if steps is None else steps
    fit = n * mission.ts - mission.timing.home_hold
    return {
        vid: route_guess(mission, mission.vehicle(vid), visits, n, fit_within=fit)
        for vid, visits in assignment.routes.items()
    }


# ---- the NLP ------------------------------------------------------------------------------------


@dataclass
class OptimizerOptions:
    """IPOPT and formulation settings (see the module docstring for why these defaults).

    Termination is by IPOPT's tolerances and iteration count (the same answer on a loaded
    machine); ``max_cpu_time`` is only a last resort, and a solve stopped by it says so in its
    status (``Maximum_CpuTime_Exceeded``).
    """

    max_iter: int = 300
    tol: float = 1e-4
    acceptable_tol: float = 1e-3
    acceptable_iter: int = 3  # stop after this many consecutive "acceptable" iterations
    max_cpu_time: float = 120.0
    hessian: str = "limited-memory"
    mu_strategy: str = "monotone"  # measured: fewer iterations than "adaptive" on eq. 5
    mu_linear_decrease: float = 0.1  # monotone barrier: μ ← 0.1 μ (IPOPT's 0.2: 21 → 19 it.)
    end_at_rest: bool = True
    margin_constraint: bool = False  # pass ρ̃ >= ζ to IPOPT as a constraint (see module doc)
    accel_change_weight: float = 0.0  # μ (s⁴/m): objective ρ̃ − μ Σ_k ‖a_{k+1} − a_k‖²
    stop_at_smooth: float | None = None  # stop IPOPT once ρ̃ reaches this value
    stop_at_exact: float | None = None  # stop IPOPT once the exact ρ of the iterate reaches it
    print_level: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class NLPSolution:
    """Result of one :meth:`TrajectoryOptimizer.solve`: per-drone p, v, a (K, 3) and figures.

    ``smooth_robustness`` is ρ̃ (eq. 5, or ^wρ̃ of eq. 6) of the returned samples, ``objective``
    what IPOPT maximised (ρ̃ minus the smoothness term, if any)."""

    p: dict[str, np.ndarray]
    v: dict[str, np.ndarray]
    a: dict[str, np.ndarray]
    smooth_robustness: float
    iterations: int
    solve_time: float
    status: str
    success: bool
    history: list[tuple[int, float]] = field(default_factory=list)  # (iteration, objective)
    objective: float = float("nan")


IterationCallback = Callable[[int, float, float], None]  # (iteration, ρ̃, primal infeasibility)
Pin = tuple[int, Any, Any, Any]  # (sample k, p_k | None, v_k | None, a_k | None)

ACTIVATION_OFFSET = 1e3  # m: ρ̃_q + (1 − active_q)·1e3 drops task q out of every soft-min


def _stable_windows(mission: Mission) -> bool:
    """Exact per-window shifts when λ_temporal × (the largest robustness spread the workspace
    allows) could underflow the shared window sums (see planning/stl/smooth.py)."""
    ws = mission.world.workspace
    spread = float(np.linalg.norm(ws.size)) + 1.0
    return mission.planner.lambdas.temporal * spread > 600.0


class TrajectoryOptimizer:
    """The NLP of eq. 5 / eq. 6 for one mission shape, built once and solved many times.

    Shape = mission geometry, planned drones, tasks, number of steps N, which other drones are
    fixed (their positions are parameters), weighted or not and the spec parts (safety, home).
    Everything that varies per solve is an argument of :meth:`solve`: initial states, limits,
    pinned samples, fixed drones' positions, which tasks are active, final state, initial guess.

    ``task_ids``: target ids, blade ids (every side) or blade side ids. Each task sub-spec
    (tr.q, bla.s) has an activation parameter: ``solve(active=...)`` switches tasks off without
    rebuilding (ρ̃_q + (1 − a_q)·10³ leaves every soft-min above it), so one solver serves any
    subset of its tasks (attrition solvers are built at flight start).
    """

    def __init__(
        self,
        mission: Mission,
        vehicle_ids: Sequence[str] | None = None,
        task_ids: Sequence[str] | None = None,
        steps: int | None = None,
        fixed_ids: Sequence[str] = (),
        weighted: bool = False,
        safety: bool = True,
        home: bool = True,
        options: OptimizerOptions | None = None,
    ) -> None:
        import casadi as ca

        from planning.stl.smooth import SmoothEvaluator

        t0 = time.perf_counter()
        self.mission = mission
        self.options = options or OptimizerOptions()
        self.fixed_ids = tuple(fixed_ids)
        self.vehicle_ids = tuple(vehicle_ids or [v for v in mission.vehicle_ids
                                                 if v not in self.fixed_ids])
        self.steps = mission.timing.steps if steps is None else int(steps)
        self.weighted = weighted
        self.ts = mission.ts
        self._lock = threading.Lock()
        n, k_len = self.steps, self.steps + 1
        dummy = {vid: np.zeros((k_len, 3)) for vid in self.fixed_ids}
        self.spec = MissionSpec.build(
            mission, vehicles=self.vehicle_ids, tasks=task_ids,
            horizon=n * self.ts, fixed_positions=dummy, safety=safety, home=home and "settle",
        )
        self.task_ids = self.spec.tasks
        self._safety, self._home = safety, home
        # the task sub-specs and their units (target id or side id), one activation each
        self._task_subs = [s for s in self.spec.subspecs if s.category in ("tr", "bla")]
        self.task_units = tuple(s.side or s.task for s in self._task_subs)  # type: ignore[misc]

        # decision vector: per drone [p (K×3), v (K×3), a (K×3)], column-major per block
        self._block = 9 * k_len
        x = ca.MX.sym("x", self._block * len(self.vehicle_ids))
        positions: dict[str, Any] = {}
        constraints = []
        smooth_acc = 0
        ts = self.ts
        self._slices: dict[str, tuple[slice, slice, slice]] = {}
        for i, vid in enumerate(self.vehicle_ids):
            base = i * self._block
            sl = tuple(slice(base + j * 3 * k_len, base + (j + 1) * 3 * k_len) for j in range(3))
            self._slices[vid] = sl  # type: ignore[assignment]
            p = ca.reshape(x[sl[0]], k_len, 3)
            v = ca.reshape(x[sl[1]], k_len, 3)
            a = ca.reshape(x[sl[2]], k_len, 3)
            positions[vid] = p
            constraints.append(ca.vec(p[1:, :] - p[:-1, :] - ts * v[:-1, :]
                                      - 0.5 * ts * ts * a[:-1, :]))
            constraints.append(ca.vec(v[1:, :] - v[:-1, :] - ts * a[:-1, :]))
            if self.options.accel_change_weight > 0:
                smooth_acc = smooth_acc + ca.sumsqr(a[1:, :] - a[:-1, :])
        params = []
        for vid in self.fixed_ids:
            sym = ca.MX.sym(f"fixed_{vid}", k_len, 3)
            positions[vid] = sym
            params.append(ca.vec(sym))
        active = ca.MX.sym("active", len(self._task_subs))
        params.append(active)
        # 1 where a task window (◇ of tr / bla) may start: 0 on a pinned prefix of virtual
        # samples, whose dwell in a box is not real
        may_start = ca.MX.sym("may_start", k_len)
        params.append(may_start)
        offsets: dict[Any, Any] = {}
        for i, s in enumerate(self._task_subs):
            offsets[s.formula] = (1 - active[i]) * ACTIVATION_OFFSET
            child = s.formula.child  # type: ignore[attr-defined]
            offsets[child] = (lambda lo, hi, m=may_start:
                              (m[lo:hi + 1] - 1) * ACTIVATION_OFFSET)
        # recovery from a violation the initial state already has: on the first samples
        # (grace_k = 1) the predicate of safety sub-spec i is lifted by excuse_i = slack − ρ_i(0),
        # so "never worse than now by more than slack" counts as satisfied there and the
        # other specs keep their weight in the soft-min (0 everywhere by default)
        self._safety_subs = [s for s in self.spec.subspecs if s.category in ("ws", "obs", "dis")]
        grace = ca.MX.sym("grace", k_len)
        excuse = ca.MX.sym("excuse", len(self._safety_subs))
        params += [grace, excuse]
        for i, s in enumerate(self._safety_subs):
            child = s.formula.child  # type: ignore[attr-defined]
            offsets[child] = (lambda lo, hi, g=grace, e=excuse[i]: g[lo:hi + 1] * e)
        # one MX graph of whole-vector operations (a few thousand nodes whatever N is): built
        # in ~0.1 s, and its gradient costs ~1.5 ms (an expanded SX graph: 1.4 s, 6.7 ms)
        evaluator = SmoothEvaluator(positions, mission.planner.lambdas, weighted,
                                    stable_windows=_stable_windows(mission), offsets=offsets)
        rho = evaluator.evaluate(self.spec.formula, 0, 0)[0]
        self._n_dyn = sum(c.shape[0] for c in constraints)
        g = ca.vertcat(*constraints)
        if self.options.margin_constraint:
            g = ca.vertcat(g, rho)
        p_sym = ca.vertcat(*params)
        objective = rho - self.options.accel_change_weight * smooth_acc
        t_graph = time.perf_counter() - t0
        self._rho_fn = ca.Function("rho", [x, p_sym], [rho])
        opts = self.options
        ipopt = {
            "hessian_approximation": opts.hessian,
            "mu_strategy": opts.mu_strategy,
            "mu_linear_decrease_factor": opts.mu_linear_decrease,
            "tol": opts.tol,
            "acceptable_tol": opts.acceptable_tol,
            "acceptable_iter": opts.acceptable_iter,
            "max_iter": opts.max_iter,
            "max_cpu_time": opts.max_cpu_time,
            "print_level": opts.print_level,
            "linear_solver": "mumps",
            "sb": "yes",
        }
        ipopt.update(opts.extra)
        self._callback = _IterationRecorder(x.shape[0], g.shape[0], p_sym.shape[0])
        nlp = {"x": x, "f": -objective, "g": g, "p": p_sym}
        self.solver = ca.nlpsol(
            "stl_nlp", "ipopt", nlp,
            {"ipopt": ipopt, "print_time": False,
             "iteration_callback": self._callback, "error_on_fail": False},
        )
        self.last_solution_x: np.ndarray | None = None
        self.n_x = int(x.shape[0])
        self.n_g = int(g.shape[0])
        self.n_p = int(p_sym.shape[0])
        self.graph_time = t_graph
        self.build_time = time.perf_counter() - t0
        self._exact_specs: dict[tuple[str, ...], MissionSpec] = {}
        log.info("NLP built: %d variables, %d constraints, graph %.2f s, nlpsol %.2f s",
                 self.n_x, self.n_g, t_graph, self.build_time - t_graph)

    # ---- helpers -----------------------------------------------------------------------------
    def pack(self, guess: Mapping[str, StateGuess]) -> np.ndarray:
        x0 = np.zeros(self.n_x)
        for vid in self.vehicle_ids:
            g = guess[vid]
            sl = self._slices[vid]
            x0[sl[0]] = np.asarray(g.p, float).reshape(-1, order="F")
            x0[sl[1]] = np.asarray(g.v, float).reshape(-1, order="F")
            x0[sl[2]] = np.asarray(g.a, float).reshape(-1, order="F")
        return x0

    def unpack(self, x: np.ndarray) -> dict[str, StateGuess]:
        k_len = self.steps + 1
        out = {}
        for vid in self.vehicle_ids:
            sl = self._slices[vid]
            out[vid] = StateGuess(
                p=x[sl[0]].reshape(k_len, 3, order="F").copy(),
                v=x[sl[1]].reshape(k_len, 3, order="F").copy(),
                a=x[sl[2]].reshape(k_len, 3, order="F").copy(),
            )
        return out

    def active_units(self, active: Collection[str] | Mapping[str, bool] | None) -> set[str]:
        """The task units (targets, sides) switched on by ``active``: None = all; a collection
        of target / blade / side ids (a blade id means all its sides); or {id: bool}."""
        if active is None:
            return set(self.task_units)
        if isinstance(active, Mapping):
            active = [k for k, on in active.items() if on]
        wanted = set(active)
        return {u for u, s in zip(self.task_units, self._task_subs, strict=True)
                if u in wanted or s.task in wanted}

    def _params(self, fixed_positions: Mapping[str, np.ndarray] | None, start_step: int,
                active: set[str], first_start: int = 0,
                recover: Mapping[str, float] | None = None, grace_steps: int = 0
                ) -> np.ndarray:
        k_len = self.steps + 1
        parts = []
        for vid in self.fixed_ids:
            if not fixed_positions or vid not in fixed_positions:
                raise ValueError(f"fixed drone {vid!r} needs its positions")
            arr = np.asarray(fixed_positions[vid], float).reshape(-1, 3)
            idx = np.minimum(np.arange(start_step, start_step + k_len), len(arr) - 1)
            parts.append(arr[idx].reshape(-1, order="F"))
        parts.append(np.array([1.0 if u in active else 0.0 for u in self.task_units]))
        parts.append((np.arange(k_len) >= first_start).astype(float))
        recover = recover or {}
        parts.append((np.arange(k_len) < grace_steps).astype(float) if recover
                     else np.zeros(k_len))
        parts.append(np.array([float(recover.get(s.name, 0.0)) for s in self._safety_subs]))
        return np.concatenate(parts)

    def _bounds(
        self,
        initial: Mapping[str, tuple[Sequence[float], Sequence[float]]],
        limits: Mapping[str, Limits],
        final: Mapping[str, tuple[Any, Any]] | None,
        pins: Mapping[str, Sequence[Pin]] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        k_len = self.steps + 1
        lbx = np.full(self.n_x, -np.inf)
        ubx = np.full(self.n_x, np.inf)
        for vid in self.vehicle_ids:
            sl = self._slices[vid]
            lim = limits[vid]
            p0, v0 = initial[vid]
            lo_v = np.repeat(lim.velocity.lo[None, :], k_len, 0)
            hi_v = np.repeat(lim.velocity.hi[None, :], k_len, 0)
            lo_a = np.repeat(lim.acceleration.lo[None, :], k_len, 0)
            hi_a = np.repeat(lim.acceleration.hi[None, :], k_len, 0)
            lo_p = np.full((k_len, 3), -np.inf)
            hi_p = np.full((k_len, 3), np.inf)
            v0c = np.clip(np.asarray(v0, float), lim.velocity.lo, lim.velocity.hi)
            lo_p[0] = hi_p[0] = np.asarray(p0, float)
            lo_v[0] = hi_v[0] = v0c
            lo_a[-1] = hi_a[-1] = 0.0  # a_N does not act on the horizon
            if final and vid in final:
                pf, vf = final[vid]
                if pf is not None:
                    lo_p[-1] = hi_p[-1] = np.asarray(pf, float)
                if vf is not None:
                    lo_v[-1] = hi_v[-1] = np.asarray(vf, float)
            elif self.options.end_at_rest:
                lo_v[-1] = hi_v[-1] = 0.0
            for k, pk, vk, ak in (pins or {}).get(vid, ()):
                if not 0 <= k < k_len:
                    raise ValueError(f"pin of {vid} at sample {k} outside 0..{k_len - 1}")
                for lo, hi, value in ((lo_p, hi_p, pk), (lo_v, hi_v, vk), (lo_a, hi_a, ak)):
                    if value is not None:
                        lo[k] = hi[k] = np.asarray(value, float)
            for blk, lo, hi in ((sl[0], lo_p, hi_p), (sl[1], lo_v, hi_v), (sl[2], lo_a, hi_a)):
                lbx[blk] = lo.reshape(-1, order="F")
                ubx[blk] = hi.reshape(-1, order="F")
        return lbx, ubx

    def exact_spec(
        self, fixed_positions: Mapping[str, np.ndarray] | None = None, fixed_start_step: int = 0,
        active: Collection[str] | Mapping[str, bool] | None = None,
    ) -> MissionSpec:
        """The spec with the fixed drones' real positions and only the ``active`` tasks, for
        exact evaluation of a result (``self.spec`` holds zero dummies for fixed drones)."""
        units = self.active_units(active)
        tasks = tuple(u for u in self.task_units if u in units)
        if not self.fixed_ids and len(tasks) == len(self.task_units):
            return self.spec
        fixed = {vid: np.asarray(fixed_positions[vid], float)  # type: ignore[index]
                 for vid in self.fixed_ids}
        return MissionSpec.build(
            self.mission, vehicles=self.vehicle_ids, tasks=tasks,
            horizon=self.steps * self.ts, fixed_positions=fixed, start_step=fixed_start_step,
            safety=self._safety, home=self._home)

    def smooth_robustness(self, x: np.ndarray, params: np.ndarray | None = None) -> float:
        """ρ̃ of a decision vector (``params`` default: no fixed drones, every task active)."""
        if params is None:
            params = self._params({}, 0, set(self.task_units), 0)
        return float(self._rho_fn(x, params))

    # ---- solve -------------------------------------------------------------------------------
    def solve(
        self,
        guess: Mapping[str, StateGuess],
        initial: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None,
        limits: Mapping[str, Limits] | None = None,
        fixed_positions: Mapping[str, np.ndarray] | None = None,
        fixed_start_step: int = 0,
        final: Mapping[str, tuple[Sequence[float] | None, Sequence[float] | None]] | None = None,
        on_iteration: IterationCallback | None = None,
        stop_at_smooth: float | None = None,
        pins: Mapping[str, Sequence[Pin]] | None = None,
        active: Collection[str] | Mapping[str, bool] | None = None,
        stop_at_exact: float | None = None,
        deadline: float | None = None,
        first_start: int = 0,
        recover: Mapping[str, float] | None = None,
        grace_steps: int = 0,
    ) -> NLPSolution:
        """Solve from ``guess`` (per drone p, v, a on the K samples).

        ``initial``: (p_0, v_0) per drone (default: the guess's first sample). ``limits``: per
        drone (default: nominal). ``fixed_positions``: the fixed drones' (K', 3) positions on
        the mission grid, used from ``fixed_start_step``. ``final``: optional (p_N, v_N) per drone
        (``None`` entries leave it free). ``pins``: per drone (k, p_k, v_k, a_k) samples fixed
        through their bounds (``None`` leaves that part free), e.g. a₀ for acceleration
        continuity at a splice or a pinned prefix. ``active``: the tasks on (see
        :meth:`active_units`). ``stop_at_smooth`` / ``stop_at_exact`` end IPOPT early once the
        iterate's ρ̃ / exact ρ (of the active spec) reaches that value. ``deadline``
        (``time.perf_counter()`` seconds): IPOPT is stopped at the first iteration after it and
        the best dynamically feasible iterate is returned (status ``Stopped_At_Deadline``).
        ``first_start``: task windows (◇ of tr / bla) may only start at samples >= it (a pinned
        prefix of virtual samples must not count as dwell or sweep time). ``recover``:
        {safety sub-spec name: lift} applied on samples < ``grace_steps`` (a state that already
        violates it: the lift is slack − its ρ at the start, see planning/replan.py).
        """
        initial = dict(initial or {})
        for vid in self.vehicle_ids:
            if vid not in initial:
                initial[vid] = (guess[vid].p[0], guess[vid].v[0])
        limits = {vid: (limits or {}).get(vid, self.mission.vehicle(vid).limits)
                  for vid in self.vehicle_ids}
        lbx, ubx = self._bounds(initial, limits, final, pins)
        x0 = np.clip(self.pack(guess), lbx, ubx)
        units = self.active_units(active)
        params = self._params(fixed_positions, fixed_start_step, units, first_start, recover,
                              grace_steps)
        lbg = np.zeros(self.n_g)
        ubg = np.zeros(self.n_g)
        if self.options.margin_constraint:
            lbg[-1], ubg[-1] = self.mission.planner.margin, np.inf
        exact_target = stop_at_exact if stop_at_exact is not None else self.options.stop_at_exact
        exact_fn = None
        if exact_target is not None:
            # the exact ρ of the real samples (from first_start: a pinned prefix is virtual)
            k_len = self.steps + 1
            fixed_now = {}
            for vid in self.fixed_ids:
                arr = np.asarray(fixed_positions[vid], float).reshape(-1, 3)  # type: ignore[index]
                idx = np.minimum(np.arange(fixed_start_step, fixed_start_step + k_len),
                                 len(arr) - 1)
                fixed_now[vid] = arr[idx][first_start:]
            tasks = tuple(u for u in self.task_units if u in units)
            spec = MissionSpec.build(
                self.mission, vehicles=self.vehicle_ids, tasks=tasks,
                horizon=(self.steps - first_start) * self.ts, fixed_positions=fixed_now,
                safety=self._safety, home=self._home)

            def exact_fn(xk: np.ndarray) -> float:
                st = self.unpack(xk)
                return spec.robustness({vid: g.p[first_start:] for vid, g in st.items()})

        with self._lock:
            self._callback.reset(on_iteration, stop_at_smooth if stop_at_smooth is not None
                                 else self.options.stop_at_smooth, exact_fn, exact_target,
                                 deadline)
            t0 = time.perf_counter()
            res = self.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=params)
            solve_time = time.perf_counter() - t0
            stats = self.solver.stats()
            stopped = self._callback.stopped
            reason = self._callback.reason
            best_x = self._callback.best_x
            history = list(self._callback.history)
        x = np.asarray(res["x"], float).reshape(-1)
        if reason == "deadline" and best_x is not None:
            x = best_x
        x = np.clip(x, lbx, ubx)
        states = self.unpack(x)
        p_out, v_out, a_out = {}, {}, {}
        for vid, st in states.items():
            # re-integrate so p, v obey the discrete dynamics exactly from the initial state
            p, v = _rollout(st.p[0], st.v[0], st.a[:-1], self.ts)
            p_out[vid], v_out[vid], a_out[vid] = p, v, st.a
        status = str(stats.get("return_status", "unknown"))
        if stopped:
            status = "Stopped_At_Deadline" if reason == "deadline" else \
                "Stopped_At_Target_Robustness"
        self.last_solution_x = x
        packed = self.pack({vid: StateGuess(p_out[vid], v_out[vid], a_out[vid])
                            for vid in self.vehicle_ids})
        rho = float(self._rho_fn(packed, params))
        return NLPSolution(
            p=p_out, v=v_out, a=a_out,
            smooth_robustness=rho,
            iterations=int(stats.get("iter_count", len(history))),
            solve_time=solve_time,
            status=status,
            success=bool(stats.get("success", False)) or (stopped and reason == "target"),
            history=history,
            objective=-float(res["f"]),
        )


def _iteration_recorder_class() -> type:
    import casadi as ca

    class Recorder(ca.Callback):
        """IPOPT iteration callback: records (iteration, ρ̃), reports progress, stops early."""

        def __init__(self, nx: int, ng: int, np_: int) -> None:
            ca.Callback.__init__(self)
            self.nx, self.ng, self.np_ = nx, ng, np_
            self.history: list[tuple[int, float]] = []
            self.on_iteration: IterationCallback | None = None
            self.target: float | None = None
            self.exact_fn: Callable[[np.ndarray], float] | None = None
            self.exact_target: float | None = None
            self.deadline: float | None = None
            self.stopped = False
            self.reason: str | None = None  # "target" | "deadline"
            self.best_x: np.ndarray | None = None  # best dynamically feasible iterate
            self.best_value = -np.inf
            self.last_time: float | None = None
            self.construct("iteration_recorder", {})

        def reset(
            self,
            on_iteration: IterationCallback | None,
            target: float | None,
            exact_fn: Callable[[np.ndarray], float] | None = None,
            exact_target: float | None = None,
            deadline: float | None = None,
        ) -> None:
            self.history = []
            self.on_iteration = on_iteration
            self.target = target
            self.exact_fn = exact_fn
            self.exact_target = exact_target
            self.deadline = deadline
            self.stopped = False
            self.reason = None
            self.best_x = None
            self.best_value = -np.inf
            self.last_time = time.perf_counter()

        def get_n_in(self) -> int:
            return ca.nlpsol_n_out()

        def get_n_out(self) -> int:
            return 1

        def get_name_in(self, i: int) -> str:
            return ca.nlpsol_out(i)

        def get_name_out(self, i: int) -> str:
            return "ret"

        def get_sparsity_in(self, i: int) -> Any:
            name = ca.nlpsol_out(i)
            if name == "f":
                return ca.Sparsity.scalar()
            if name in ("x", "lam_x"):
                return ca.Sparsity.dense(self.nx)
            if name in ("g", "lam_g"):
                return ca.Sparsity.dense(self.ng)
            if name == "lam_p":
                return ca.Sparsity.dense(self.np_)
            return ca.Sparsity(0, 0)

        def eval(self, arg: list) -> list:
            rho = -float(arg[ca.nlpsol_out().index("f")])
            g = np.asarray(arg[ca.nlpsol_out().index("g")]).reshape(-1)
            infeas = float(np.max(np.abs(g[: self.ng]))) if g.size else 0.0
            it = len(self.history)
            self.history.append((it, rho))
            if self.on_iteration is not None:
                self.on_iteration(it, rho, infeas)
            if infeas < 1e-6:
                if rho > self.best_value:
                    self.best_value = rho
                    self.best_x = np.asarray(arg[ca.nlpsol_out().index("x")]).reshape(-1).copy()
                if self.target is not None and rho >= self.target:
                    self.stopped, self.reason = True, "target"
                elif self.exact_fn is not None and self.exact_target is not None:
                    x = np.asarray(arg[ca.nlpsol_out().index("x")]).reshape(-1)
                    if self.exact_fn(x) >= self.exact_target:
                        self.stopped, self.reason = True, "target"
            now = time.perf_counter()
            # stop before an iteration that would end past the deadline (the last one's length
            # is the estimate), not only after one that did
            step = now - self.last_time if self.last_time is not None else 0.0
            self.last_time = now
            if not self.stopped and self.deadline is not None and now + step >= self.deadline:
                self.stopped, self.reason = True, "deadline"
            return [1 if self.stopped else 0]

    return Recorder


_RECORDER_CLASS: type | None = None


def _IterationRecorder(nx: int, ng: int, np_: int) -> Any:  # noqa: N802 - a class factory
    global _RECORDER_CLASS
    if _RECORDER_CLASS is None:
        _RECORDER_CLASS = _iteration_recorder_class()
    return _RECORDER_CLASS(nx, ng, np_)


# ---- cache of built solvers ---------------------------------------------------------------------

_CACHE: dict[str, TrajectoryOptimizer] = {}


def _shape_key(mission: Mission, **shape: Any) -> str:
    digest = hashlib.sha1(mission.model_dump_json().encode()).hexdigest()
    return digest + repr(sorted((k, repr(v)) for k, v in shape.items()))


def get_optimizer(
    mission: Mission,
    vehicle_ids: Sequence[str] | None = None,
    task_ids: Sequence[str] | None = None,
    steps: int | None = None,
    fixed_ids: Sequence[str] = (),
    weighted: bool = False,
    safety: bool = True,
    home: bool = True,
    options: OptimizerOptions | None = None,
) -> TrajectoryOptimizer:
    """A :class:`TrajectoryOptimizer` for this mission shape, built on first use and cached."""
    opts = options or OptimizerOptions()
    key = _shape_key(mission, vehicle_ids=tuple(vehicle_ids or ()), task_ids=tuple(
        task_ids or ()), steps=steps, fixed_ids=tuple(fixed_ids), weighted=weighted,
        safety=safety, home=home, options=opts)
    opt = _CACHE.get(key)
    if opt is None:
        opt = TrajectoryOptimizer(mission, vehicle_ids, task_ids, steps, fixed_ids, weighted,
                                  safety, home, opts)
        _CACHE[key] = opt
    return opt


def clear_cache() -> None:
    _CACHE.clear()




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


def plan_mission(
    mission: Mission,
    init: str = "milp",
    weighted: bool | None = False,
    options: OptimizerOptions | None = None,
    progress: ProgressCallback | None = None,
    reuse: bool = True,
    milp_limits: MilpLimits | None = None,
    verbose: bool = False,
) -> Plan:
    """MILP (eq. 4) → warm start → NLP (eq. 5 / 6) → exact robustness and limits → :class:`Plan`.

    ``init``: ``"milp"`` (paper), ``"straight"`` or ``"hover"`` (§5.2 comparison, no MILP
    warm start). ``weighted``: True solves eq. 6 with ``mission.weights``; False eq. 5; None
    ("auto") solves eq. 5 and, if that plan fails and the mission has non-uniform weights,
    eq. 6 too, keeping the plan with the larger exact (unweighted) robustness. ``reuse`` takes
    the built NLP from the per-shape cache. ``milp_limits``: when the MILP stops (default
    :class:`planning.assignment.MilpLimits`); ``verbose``: the solvers' own logs. The plan's
    ``feasible`` is exact ρ > 0 and every limit kept — never the solver's say-so.
    """
    if init not in INIT_MODES:
        raise ValueError(f"init must be one of {INIT_MODES}, not {init!r}")
    emit = progress or (lambda stage, info: None)
    t_start = time.perf_counter()
    stats: dict[str, Any] = {"init": init}
    assignment: Assignment | None = None
    t_milp = 0.0
    if init == "milp":
        emit("milp", {})
        t = time.perf_counter()
        try:
            assignment = assign_tasks(mission, limits=milp_limits, verbose=verbose)
        except AssignmentError as exc:
            raise AssignmentError(f"task assignment failed: {exc}") from None
        t_milp = time.perf_counter() - t
        guess = warm_start(mission, assignment)
        stats["milp"] = dict(assignment.report(), mip_gap=assignment.mip_gap,
                             routes=assignment.task_order(), warnings=assignment.warnings)
        emit("milp_done", {"time": t_milp, "assignment": assignment})
    elif init == "hover":
        guess = {v.id: hover_guess(v.start, mission.timing.steps) for v in mission.vehicles}
    else:
        guess = {v.id: straight_guess(mission, v, mission.timing.steps)
                 for v in mission.vehicles}

    base = options or OptimizerOptions()
    zeta = mission.planner.margin
    runs: list[tuple[bool, OptimizerOptions]] = [(bool(weighted) if weighted is not None
                                                  else False, base)]
    results = []
    retried = False
    while runs:
        use_weights, opts = runs.pop(0)
        use_weights = use_weights and mission.weights is not None
        emit("build", {"weighted": use_weights})
        t = time.perf_counter()
        if reuse:
            opt = get_optimizer(mission, weighted=use_weights, options=opts)
        else:
            opt = TrajectoryOptimizer(mission, weighted=use_weights, options=opts)
        t_build = time.perf_counter() - t
        emit("solve", {"n_x": opt.n_x, "n_g": opt.n_g, "build_time": t_build})

        def on_iter(it: int, rho: float, infeas: float) -> None:
            emit("iteration", {"iteration": it, "smooth": rho, "infeasibility": infeas})

        sol = opt.solve(guess, on_iteration=on_iter)
        plan = _make_plan(mission, opt, sol, assignment, use_weights)
        results.append((plan, t_build, sol, opt, opts))
        met = plan.feasible and sol.smooth_robustness >= zeta
        if not met and not retried and opts.mu_strategy == "monotone":
            # the monotone barrier is the faster strategy (21 vs 31 iterations on the paper's
            # scenario) but lands in a worse local optimum on some missions (measured: a 2-drone
            # mission infeasible at ρ −0.14 that the adaptive strategy solves at ρ +0.41)
            retried = True
            log.info("plan does not meet eq. 5 (ρ %.3f, ρ̃ %.3f); solving again with the "
                     "adaptive barrier strategy", plan.robustness, sol.smooth_robustness)
            runs.append((use_weights, replace(opts, mu_strategy="adaptive")))
        elif weighted is None and not plan.feasible and _weights_differ(mission) \
                and not use_weights and not runs:
            log.info("eq. 5 plan infeasible; trying the weighted problem (eq. 6)")
            runs.append((True, base))
    plan, t_build, sol, opt, opts = max(
        results, key=lambda r: (r[0].feasible, r[2].smooth_robustness >= zeta, r[0].robustness))
    total = time.perf_counter() - t_start
    positions = {vid: tr.p for vid, tr in plan.trajectories.items()}
    smooth = smooth_robustness_of(mission, positions)
    stats.update({
        "times_s": {"milp": t_milp, "build": t_build, "solve": sol.solve_time,
                    "solve_all": sum(r[2].solve_time for r in results), "total": total},
        "iterations": sol.iterations,
        "ipopt_status": sol.status,
        "mu_strategy": opts.mu_strategy,
        "smooth_robustness": smooth,  # ρ̃ of eq. 5 (unweighted), next to the exact ρ
        "smoothing": mission.planner.lambdas.as_dict(),
        "margin": zeta,
        # eq. 5 (eq. 6 for a weighted plan: ^wρ̃ >= ζ), checked on the optimum; passed to
        # IPOPT as a constraint with OptimizerOptions.margin_constraint
        "eq5": {"smooth_robustness": sol.smooth_robustness, "margin": zeta,
                "met": bool(sol.smooth_robustness >= zeta),
                "weighted": plan.weighted,
                "constraint": "ipopt" if opts.margin_constraint else "checked"},
        "n_variables": opt.n_x, "n_constraints": opt.n_g,
        "attempts": len(results),
    })
    plan.stats.update(stats)
    emit("done", {"plan": plan})
    return plan


def _make_plan(
    mission: Mission,
    opt: TrajectoryOptimizer,
    sol: NLPSolution,
    assignment: Assignment | None,
    weighted: bool,
) -> Plan:
    """Exact report of an NLP solution: per-spec robustness, limits, visits, headings."""
    ts = mission.ts
    positions = sol.p
    specs = opt.spec.robustness_by_spec(positions)
    overall = opt.spec.robustness(positions)
    visits = visits_from_solution(mission, opt.spec, positions)
    t = np.arange(opt.steps + 1) * ts
    trajectories: dict[str, VehicleTrajectory] = {}
    limits: dict[str, LimitCheck] = {}
    for vid in opt.vehicle_ids:
        vehicle = mission.vehicle(vid)
        limits[vid] = check_limits(vid, sol.v[vid], sol.a[vid], vehicle.limits)
        yaw = plan_heading(mission, t, sol.v[vid], visits[vid])
        trajectories[vid] = VehicleTrajectory(vid, t, sol.p[vid], sol.v[vid], sol.a[vid], yaw)
    limits_ok = all(c.ok for c in limits.values())
    feasible = bool(overall > 0 and limits_ok)
    failing = sorted(name for name, r in specs.items() if not r > 0)
    stats: dict[str, Any] = {
        "unreachable_specs": {name: why for name, why in unreachable_specs(mission).items()
                              if name in specs},
        "weighted": weighted,
        "limits": {vid: {"max_speed": list(c.max_speed), "max_accel": list(c.max_accel),
                         "velocity_ok": c.velocity_ok, "acceleration_ok": c.acceleration_ok}
                   for vid, c in limits.items()},
        "failing_specs": failing,
        "meets_margin": bool(overall >= mission.planner.margin),
    }
    if weighted:
        stats["weighted_robustness"] = opt.spec.weighted_robustness(positions)
    if assignment is not None:
        stats["milp_assignment"] = assignment.task_order()
    return Plan(
        mission=mission, trajectories=trajectories, assignment=visits, feasible=feasible,
        weighted=weighted, robustness=float(overall), specs=specs, stats=stats,
    )
