"""The whole planning pipeline: MILP (eq. 4) → warm start → NLP (eq. 5/6) → exact report."""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from typing import Any

import numpy as np

from planning.assignment import Assignment, AssignmentError, MilpLimits, assign_tasks
from planning.heading import plan_heading
from planning.mission import Mission
from planning.optimizer.builder import TrajectoryOptimizer, get_optimizer
from planning.optimizer.evaluation import (
    LimitCheck,
    ProgressCallback,
    _weights_differ,
    check_limits,
    unreachable_specs,
    visits_from_solution,
)
from planning.optimizer.guesses import (
    INIT_MODES,
    hover_guess,
    straight_guess,
    warm_start,
)
from planning.optimizer.options import (
    NLPSolution,
    OptimizerOptions,
)
from planning.specs import smooth_robustness_of
from planning.trajectory import Plan, VehicleTrajectory

log = logging.getLogger(__name__)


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

    One function: the pipeline of the paper's §4, step after step in the order they run."""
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
