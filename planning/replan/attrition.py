"""Attrition-aware reassignment: MILP (eq. 4) warm start, eq. 5/6 for the survivors, drops."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from planning.assignment import AssignmentError, assign_tasks
from planning.mission import Limits, Mission
from planning.optimizer import (
    NLPSolution,
    StateGuess,
    route_guess,
    visits_from_solution,
)
from planning.primitives import flight_time
from planning.replan.corrections import (
    _extend,
    _pad_prefix,
    _scaled,
    _splice_samples,
    _track,
    _window_positions,
    _worst,
)
from planning.replan.requests import (
    AttritionRequest,
    AttritionResult,
    DroneState,
)
from planning.replan.units import (
    TaskUnit,
    _sides,
    _unit_rho,
    route_units,
    unit_tasks,
)
from planning.trajectory import TaskVisit, VehicleTrajectory

log = logging.getLogger(__name__)


class _Attrition:
    """Reassignment after a loss (a part of :class:`Replanner`)."""

    # ---- attrition ---------------------------------------------------------------------------
    def remaining_units(self, done: Collection[str]) -> list[str]:
        """Units not done, in mission order."""
        return [u for u in self.units if u not in done]

    def reassign(self, req: AttritionRequest) -> AttritionResult:
        """Reassign the tasks left to the survivors (:meth:`reassign_here`), in the worker
        process when there is one (:attr:`remote`), waited for until the deadline plus
        ``attrition_grace``; a reassignment not back by then is refused (status
        ``deadline``): the survivors fly their own checked plans on."""
        remote = getattr(self, "remote", None)
        if remote is None:
            return self.reassign_here(req)
        t0 = time.perf_counter()
        deadline = (req.deadline if req.deadline is not None
                    else t0 + self.settings.attrition_budget)
        res = remote.reassign(req, deadline + self.settings.attrition_grace)
        if res is not None:
            return res
        remaining = self.remaining_units(req.done)
        why = "the reassignment was not back from the worker by its deadline"
        return AttritionResult(False, {}, {}, remaining, dict.fromkeys(remaining, why), {},
                               math.nan, {}, {}, int(req.splice_step), 0.0, 0.0, 0.0,
                               time.perf_counter() - t0, "deadline", why, True)

    def reassign_here(self, req: AttritionRequest) -> AttritionResult:
        """Reassign the tasks left to the survivors (see the module docstring).

        MILP (eq. 4) for the warm start → eq. 5/6 for the survivors over [t_s, T_N] on the
        pre-built solver (every unit has an activation parameter) → exact check; while a kept
        unit is still violated (exact ρ <= 0) and the deadline allows another solve, the worst
        one (lowest category weight, then lowest ρ) is switched off and the solve repeated from
        the last solution. Returns before ``req.deadline``.

        One function: the steps share one deadline budget and the partial result, and each
        step's fall-back depends on the one before."""
        t0 = time.perf_counter()
        m = self.mission
        ts = m.ts
        k_s = int(req.splice_step)
        n = m.timing.steps - k_s
        deadline = (req.deadline if req.deadline is not None
                    else t0 + self.settings.attrition_budget) - self.settings.guard
        survivors = [v for v in req.survivors if v not in req.lost]
        remaining = self.remaining_units(req.done)
        dropped: dict[str, str] = {}
        lost_fixed = {vid: np.asarray(p, float).reshape(1, 3) for vid, p in req.lost.items()}
        times = {"milp": 0.0, "build": 0.0, "solve": 0.0}
        caps = dict(req.caps or {})

        def fail(status: str, message: str, hit: bool = False) -> AttritionResult:
            for u in remaining:
                dropped.setdefault(u, message)
            return AttritionResult(False, {}, {}, remaining, dropped, {}, math.nan, {}, {},
                                   k_s, times["milp"], times["build"], times["solve"],
                                   time.perf_counter() - t0, status, message, hit)

        if not survivors:
            return fail("no_survivors", "no drone left")
        if n <= self.n_home + 1:
            return fail("too_late", "too little mission time left")
        lims = {s: self.limits(s, caps.get(s)) for s in survivors}
        kept: list[str] = []
        for u in remaining:
            unit = self.units[u]
            if not any(m.vehicle(s).can_serve(unit.requires) for s in survivors):
                dropped[u] = (f"no surviving drone has the capabilities {list(unit.requires)} "
                              f"({', '.join(survivors)})")
            elif (why := self._unreachable(unit, survivors, req.states, k_s, lims)):
                dropped[u] = why
            else:
                kept.append(u)
        states = {s: req.states[s].clipped(lims[s], ts) for s in survivors}
        try:
            visits = self._routes(kept, survivors, states, k_s, times)
        except AssignmentError as exc:
            return fail("milp_failed", f"reassignment MILP failed: {exc}")
        n_b = self.mission_bucket(n)
        pad = n_b - n
        entry = self.reassignment_shape(survivors, list(lost_fixed), n_b)
        # with presence parameters every drone not surviving is absent: the lost ones at their
        # last positions (obstacles), any other (lost earlier, position unknown) gone
        absent: dict[str, Any] = {}
        if entry.presence:
            absent = {v: (lost_fixed[v][0] if v in lost_fixed else None)
                      for v in m.vehicle_ids if v not in survivors}
        was_ready = self.ready(entry)
        scoped, relaxed = self.scoped(_sides([self.units[u] for u in kept]))
        guess: dict[str, StateGuess] = {}
        initial: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        pins: dict[str, list[tuple[int, Any, Any, Any]]] = {}
        for s in survivors:
            g = route_guess(relaxed, relaxed.vehicle(s), visits.get(s, []), n,
                            origin=states[s].p, v_origin=states[s].v, limits=lims[s],
                            fit_within=n * ts - m.timing.home_hold)
            initial[s], pins[s], guess[s] = _pad_prefix(states[s], g, pad, ts)
        fixed = {} if entry.presence else {
            o: _window_positions(arr, k_s, n, pad) for o, arr in lost_fixed.items()}
        best: tuple[Any, ...] | None = None
        hit = False
        target = min(m.planner.margin, self.settings.attrition_target) \
            if self.settings.stop_at_margin else None
        while True:
            try:
                sol = self._solve(entry, guess, initial, lims, fixed, None, pins, deadline,
                                  active=kept, first_start=pad, stop_at_exact=target,
                                  absent=absent)
            except Exception as exc:  # noqa: BLE001 - a solver failure
                return fail("solver_failed", f"reassignment NLP failed: {exc}")
            if sol is None:
                hit = True
                break
            times["solve"] += sol.solve_time
            hit = hit or sol.status == "Stopped_At_Deadline"
            positions = {s: sol.p[s][pad:] for s in survivors}
            spec = self.window_spec(survivors, k_s, n, lost_fixed, kept, home=True)
            by_spec = spec.robustness_by_spec(positions)
            safety, task_rho = self.split(by_spec)
            ok = (bool(safety) and min(safety.values()) > 0
                  and all(np.all(np.isfinite(sol.p[s])) for s in survivors)
                  and all(self.within(sol.v[s][pad:], sol.a[s][pad:], lims[s])
                          for s in survivors))
            violated = {u: r for u, r in _unit_rho(task_rho).items() if r <= 0 and u in kept}
            if ok or best is None:
                best = (sol, list(kept), spec, by_spec, safety, task_rho, ok)
            if not ok or not violated or time.perf_counter() >= deadline:
                break
            worst = min(violated, key=lambda u, v=violated: (self._weight(u), v[u]))
            kept.remove(worst)
            dropped[worst] = (f"the replanned trajectories could not satisfy it in the time "
                              f"left (ρ = {violated[worst]:.2f})")
            log.info("reassign: dropping %s (ρ %.3f) and solving again", worst, violated[worst])
            guess = {s: StateGuess(sol.p[s], sol.v[s], sol.a[s]) for s in survivors}
        method = "optimised"
        if best is None or not best[-1]:
            # the NLP gave nothing checked by the deadline: the MILP's routes flown with the
            # primitives (the NLP's own starting point), through the exact checks
            fallback = self._route_fallback(survivors, states, guess, pad, lims, k_s, n,
                                            lost_fixed, kept, visits, relaxed)
            if fallback is not None:
                best, method = fallback, "route"
            elif best is None:
                return fail("deadline", "the reassignment solver was busy until the deadline "
                                        "and the MILP's routes failed the checks", hit)
        sol, kept, spec, by_spec, safety, task_rho, ok = best
        positions = {s: sol.p[s][pad:] for s in survivors}
        visits_new = visits_from_solution(m, spec, positions, k_s * ts)
        trajectories: dict[str, VehicleTrajectory] = {}
        routes: dict[str, list[str]] = {}
        for s in survivors:
            ref_s = _extend(req.references[s], m.timing.steps)
            v_s, a_s = sol.v[s][pad:], sol.a[s][pad:]
            yaw = self._heading(ref_s, k_s, v_s, visits_new.get(s, []))
            trajectories[s] = _splice_samples(ref_s, k_s, positions[s], v_s, a_s,
                                              hold_after=True, yaw=yaw)
            routes[s] = [u for u in route_units(visits_new.get(s, [])) if u in kept]
        at_risk = {u: r for u, r in _unit_rho(task_rho).items() if r <= 0}
        message = (f"reassigned {', '.join(kept) or 'nothing'} to {', '.join(survivors)}"
                   if ok else f"reassignment is unsafe ({_worst(safety)})")
        if not ok:
            for u in kept:
                dropped.setdefault(u, "the reassigned trajectories failed the safety check")
        if not was_ready and self.ready(entry):
            times["build"] = self.solver(entry).build_time
        total = time.perf_counter() - t0
        log.info("reassign: %s (%s); MILP %.2f s, build %.2f s, NLP %.2f s, total %.2f s",
                 message, method, times["milp"], times["build"], times["solve"], total)
        return AttritionResult(ok, trajectories if ok else {}, routes, kept, dropped, at_risk,
                               spec.robustness(positions), safety, by_spec, k_s, times["milp"],
                               times["build"], times["solve"], total,
                               sol.status if ok else "unsafe", message, hit, method)

    def _route_fallback(self, survivors: Sequence[str], states: Mapping[str, DroneState],
                        guess: Mapping[str, StateGuess], pad: int,
                        lims: Mapping[str, Limits], k_s: int, n: int,
                        lost_fixed: Mapping[str, np.ndarray], kept: Sequence[str],
                        visits: Mapping[str, Sequence[TaskVisit]] | None = None,
                        relaxed: Mission | None = None) -> tuple[Any, ...] | None:
        """The reassignment's starting point as a plan of its own: each survivor flies its
        MILP route with the primitives at its limits (``visits`` on the ``relaxed`` mission; or
        ``guess`` past the ``pad`` virtual samples, which is time-scaled to end by the home
        hold and so may exceed them), its accelerations integrated with the dynamics of eq. 5
        from its state at the splice (a₀ kept: no jump). Accepted (the same tuple the NLP loop
        keeps) when every sample is within the limits and every ws/obs/dis/hm sub-spec is > 0
        (exact); its task robustness is reported as it is (at risk where <= 0). None
        otherwise."""
        ts = self.mission.ts
        p_out: dict[str, np.ndarray] = {}
        v_out: dict[str, np.ndarray] = {}
        a_out: dict[str, np.ndarray] = {}
        for s in survivors:
            options = []
            if visits is not None and relaxed is not None:
                # the primitives at 80 % of the limits: their samples on the grid (mean
                # accelerations, sweeps) overshoot the limits they were planned at slightly
                for scale in (0.8, 0.6):
                    options.append(route_guess(relaxed, relaxed.vehicle(s), visits.get(s, []),
                                               n, origin=states[s].p, v_origin=states[s].v,
                                               limits=_scaled(lims[s], scale)))
            options.append(StateGuess(guess[s].p[pad:], guess[s].v[pad:], guess[s].a[pad:]))
            for g in options:
                if len(g.a) != n + 1:
                    continue
                p, v, a = _track(states[s], g, ts)
                if self.within(v, a, lims[s]):
                    p_out[s], v_out[s], a_out[s] = p, v, a
                    break
            if s not in p_out:
                log.info("reassign: route fallback of %s outside its limits", s)
                return None
        spec = self.window_spec(survivors, k_s, n, lost_fixed, kept, home=True)
        by_spec = spec.robustness_by_spec(p_out)
        safety, task_rho = self.split(by_spec)
        homes = [r for k, r in by_spec.items() if k.startswith("hm.")]
        if not safety or min(safety.values()) <= 0 or (homes and min(homes) <= 0):
            log.info("reassign: route fallback unsafe (%s)", _worst({**safety, **{
                k: r for k, r in by_spec.items() if k.startswith("hm.")}}))
            return None
        sol = NLPSolution(p=p_out, v=v_out, a=a_out, smooth_robustness=math.nan, iterations=0,
                          solve_time=0.0, status="route", success=True)
        # pad = 0 for the caller's slicing: these samples start at the splice
        sol.p = {s: np.vstack([np.repeat(p_out[s][:1], pad, 0), p_out[s]]) for s in survivors}
        sol.v = {s: np.vstack([np.zeros((pad, 3)), v_out[s]]) for s in survivors}
        sol.a = {s: np.vstack([np.zeros((pad, 3)), a_out[s]]) for s in survivors}
        return (sol, list(kept), spec, by_spec, safety, task_rho, True)

    def _weight(self, unit: str) -> float:
        """The wSTL category weight of a unit (tr or bla; 1 without weights)."""
        w = self.mission.weights
        kind = "bla" if self.units[unit].kind == "side" else "tr"
        return float(getattr(w, kind)) if w is not None else 1.0

    def _unreachable(self, unit: TaskUnit, survivors: Sequence[str],
                     states: Mapping[str, DroneState], k_s: int,
                     lims: Mapping[str, Limits]) -> str | None:
        """Why no survivor can serve ``unit`` in the time left even flying there and home
        directly at its limits (a lower bound on any route through it), or None."""
        m = self.mission
        t_left = m.horizon - m.timing.home_hold - k_s * m.ts
        if unit.kind == "side":
            blade = next(b for b in m.blades if any(s.id == unit.id for s in b.sides))
            side = next(s for s in blade.sides if s.id == unit.id)
            entry = np.asarray(side.leading_edge, float)
        else:
            entry = 0.5 * (unit.lo + unit.hi)
        best = math.inf
        for s in survivors:
            veh = m.vehicle(s)
            if not veh.can_serve(unit.requires):
                continue
            state = states[s]
            t = (flight_time(state.p, entry, lims[s]) + unit.duration
                 + flight_time(entry, np.asarray(veh.start, float), lims[s]))
            best = min(best, t)
        if best > t_left:
            return (f"cannot be reached, served and left for home in the {t_left:.1f} s left "
                    f"(at least {best:.1f} s at the relaxed limits)")
        return None

    def _routes(self, kept: Sequence[str], survivors: Sequence[str],
                states: Mapping[str, DroneState], k_s: int, times: dict[str, float]
                ) -> dict[str, list[TaskVisit]]:
        """MILP (eq. 4) routes of the kept units from the survivors' states (the warm start)."""
        if not kept:
            return {s: [] for s in survivors}
        units = [self.units[u] for u in kept]
        tasks = unit_tasks(units)
        relaxed = self.scoped(_sides(units))[1]
        t1 = time.perf_counter()
        try:
            limits = replace(self.settings.milp_limits, time_limit=self.settings.milp_time_limit)
            assignment = assign_tasks(
                relaxed, vehicle_ids=list(survivors), task_ids=list(tasks),
                origins={s: states[s].p for s in survivors}, t_start=k_s * self.mission.ts,
                limits=limits)
        finally:
            times["milp"] += time.perf_counter() - t1
        return {s: list(vs) for s, vs in assignment.routes.items()}


