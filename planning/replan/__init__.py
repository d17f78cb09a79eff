"""Event-triggered replanning (paper §4.3) and attrition-aware reassignment (beyond the paper).

Single drone (paper §4.3)
-------------------------
Drone d flies its current reference p*_d (the plan with every splice so far). At the event time
t̄_k the monitor measured ‖p̃_d(t̄_k) − p*_d(t̄_k)‖ > η. The new trajectory starts at the splice
time t_s (k_s = ⌈t_s/Ts⌉, chosen from the measured latency distribution:
:meth:`LatencyModel.splice`) from the predicted state (p₀, v₀, a₀) and rejoins the reference at
t̂_k (k̂ = round(t̂_k/Ts)):

    maximise_{p,v,a}  ρ̃_ψ(p) − μ Σ‖a_{k+1} − a_k‖²   (eq. 5; ^wρ̃ of eq. 6 with weights)
    ψ = □_[0,N] (φ_ws ∧ φ_obs ∧ ⋀_m φ_dis(d, m))  ∧  ⋀_{q ∈ W} φ_q
    s.t.  p_{k+1} = p_k + Ts v_k + Ts²/2 a_k,  v_{k+1} = v_k + Ts a_k                     (ᵈS)
          ᵈv̌ <= v_k <= ᵈv̂,  ᵈǎ <= a_k <= ᵈâ     (relaxed limits ``Vehicle.replan_limits``,
                                               within the autopilot's :class:`AutopilotLimits`)
          (p_0, v_0, a_0) = (p₀, v₀, a₀)                                   (no jump at t_s)
          (p_N, v_N) = (p*(t̂), v*(t̂)),  a from t̂ on = a*(t̂)               (rejoin at t̂)

with N = k̂ − k_s, m ranging over the other drones (their current references, numeric: moving
obstacles, eq. 3d) and the lost drones (their last known positions, held), and W the tasks the
window itself must serve. t̂ is the start of d's next task in the reference (paper §4.3); since
the reference serves task u in [s_u, e_u] for n_u = T_u/Ts samples at least, any rejoin
k̂ <= L = min_u (e_u − n_u) leaves every task to the reference (W = ∅): φ (eq. 2) holds again
and the lost time is made up by t̂. The candidates are t̂ clamped into [k_s + min_window, L],
then L itself, then a later task start with W = the tasks passed on the way (a dwell or sweep
under way or missed). If none rejoins, the rest of d's mission is replanned over [t_s, T_N]
with its remaining tasks and home (eq. 3c); if nothing passes the checks d holds (brakes to
rest within its limits and hovers).

Never late, never giving up: every call returns before its deadline (the wall time
by which the splice needs the result). First the minimum-jerk correction of the offset
(:func:`correction`, exact for the dynamics) is tried at up to ``fallback_windows`` rejoin
times that leave the tasks to the reference — it costs ~1 ms and is kept if it stays within
the limits and passes the exact safety check; if its ψ already reaches ζ it is the answer (the
optimiser would start from it and stop there). Otherwise IPOPT improves on it, from it, until
the exact ρ of ψ reaches ζ (``stop_at_margin``) or the deadline (the best feasible iterate is
kept); a solver result that misses a check is discarded and the checked minimum-jerk rejoin is
returned; only when there is none either the rest of the mission, then hold.

Speed: window lengths are padded up to a few bucket lengths N_b >= N whose one-drone solvers
are built ahead (:meth:`Replanner.prepare`): the first P = N_b − N samples are pinned at rest
at p₀ − Ts·v₀/2 with a_{P−1} = v₀/Ts, which the dynamics take exactly to (p₀, v₀) at sample P
(:func:`_pad_prefix`). These virtual samples only repeat the (fixed) robustness of the initial
state, and task windows may not start in them (the optimiser's "may start" mask), so ψ over
the real samples is unchanged. Rest-of-mission and reassignment horizons use the same padding
with ``mission_buckets``; their solvers carry every unit of the drone(s) with an activation
parameter, so one solver per (drones, bucket) serves any subset of tasks left.

Safety check (before anything is flown): the EXACT robustness of every ws/obs/dis
sub-specification of the new samples against the others' references and the lost drones
(:class:`planning.specs.MissionSpec`, exact semantics) must be > 0, and every sample within the
limits the replan was allowed.

Attrition
---------
When drones are lost, the tasks (targets, blade sides) not yet done are reassigned: the MILP
(eq. 4, :func:`planning.assignment.assign_tasks`) for the survivors from their states at t_s with
the remaining tasks at the relaxed limits gives the warm start; then eq. 5 (eq. 6 with weights)
for the survivors over [t_s, T_N] with home, the lost drones as static obstacles, on the solver
pre-built for that loss at flight start. Dropped, each with its reason: tasks no survivor may
serve; tasks no survivor can reach, serve and leave for home in the time left even directly (a
lower bound); and, while the deadline allows another solve, the task the optimised
trajectories violate most (exact ρ <= 0; lowest category weight first) — switched off by its
activation parameter and solved again from the last solution. The solve stops at a satisfying
plan (exact ρ >= ``attrition_target``), not at ζ: after a loss a correct plan now beats a
better one later. What is still violated is reported as at risk.

Task units are targets and blade sides (a blade is done when all its sides are); the optimiser
and the specs take side ids as tasks directly.

Flight side (the monitor), in order:

1. at flight start: ``Replanner(mission, settings, latency=LatencyModel(prior=...))``;
   ``set_caps(vid, AutopilotLimits(...))`` per vehicle from its autopilot parameters;
   ``start_worker()`` (builds and solves move to a worker process, :mod:`planning.replan.worker`)
   and its ``prepare(vehicle_ids)`` (:meth:`Replanner.prepare_steps`: every vehicle's window
   and rest-of-mission solvers, every single loss's reassignment solver, then the rest; the
   NLP graphs from the on-disk cache, :mod:`planning.optimizer.disk_cache`); a call that needs
   a solver not built yet builds it in the worker, waited for by its deadline only;
2. on a deviation: ``timing = replanner.latency.splice("single", now, Ts, speedup)``;
   predict the state to ``timing.splice_step``; ``res = replanner.replan(ReplanRequest(...,
   splice_step=timing.splice_step, deadline=timing.deadline))``; splice ``res.trajectory`` at
   ``res.splice_time``; ``replanner.latency.observe("single", latency, res.hit_deadline)``;
3. on a loss: the same with ``"attrition"``, :class:`AttritionRequest` (``deadline=``) and
   :meth:`Replanner.reassign`.
"""

from planning.replan.corrections import correction, rejoin_reachable
from planning.replan.latency import LatencyModel, SpliceTiming
from planning.replan.replanner import Replanner
from planning.replan.requests import (
    AttritionRequest,
    AttritionResult,
    AutopilotLimits,
    DroneState,
    ReplanRequest,
    ReplanResult,
    ReplanSettings,
    reference_state,
)
from planning.replan.units import (
    SAFETY_CATEGORIES,
    TASK_CATEGORIES,
    TaskUnit,
    longest_run,
    relaxed_mission,
    route_units,
    service_window,
    task_units,
    unit_tasks,
)

__all__ = ["SAFETY_CATEGORIES", "TASK_CATEGORIES", "AttritionRequest", "AttritionResult",
           "AutopilotLimits", "DroneState", "LatencyModel", "ReplanRequest", "ReplanResult",
           "ReplanSettings", "Replanner", "SpliceTiming", "TaskUnit", "correction",
           "longest_run", "reference_state", "rejoin_reachable", "relaxed_mission",
           "route_units", "service_window", "task_units", "unit_tasks"]
