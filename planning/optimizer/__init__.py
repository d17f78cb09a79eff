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

from planning.optimizer.builder import (
    TrajectoryOptimizer,
    cache_graph,
    clear_cache,
    get_optimizer,
)
from planning.optimizer.evaluation import (
    LIMIT_TOLERANCE,
    LimitCheck,
    check_limits,
    unreachable_specs,
    visits_from_solution,
)
from planning.optimizer.guesses import (
    INIT_MODES,
    StateGuess,
    hover_guess,
    route_guess,
    straight_guess,
    warm_start,
)
from planning.optimizer.options import (
    ACTIVATION_OFFSET,
    IterationCallback,
    NLPSolution,
    OptimizerOptions,
    Pin,
)
from planning.optimizer.pipeline import plan_mission

__all__ = ["ACTIVATION_OFFSET", "INIT_MODES", "LIMIT_TOLERANCE", "IterationCallback",
           "LimitCheck", "NLPSolution", "OptimizerOptions", "Pin", "StateGuess",
           "TrajectoryOptimizer", "cache_graph", "check_limits", "clear_cache", "get_optimizer",
           "hover_guess", "plan_mission", "route_guess", "straight_guess",
           "unreachable_specs", "visits_from_solution", "warm_start"]
