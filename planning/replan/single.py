"""Single-drone event-triggered replanning (paper §4.3): minimum-jerk, optimised, rest of
mission, hold."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from planning.heading import plan_heading
from planning.mission import Limits
from planning.optimizer import (
    StateGuess,
    route_guess,
    visits_from_solution,
)
from planning.replan.corrections import (
    _extend,
    _pad_prefix,
    _splice_samples,
    _window_positions,
    _worst,
    correction,
)
from planning.replan.requests import (
    DroneState,
    ReplanRequest,
    ReplanResult,
    reference_state,
)
from planning.replan.units import (
    _sides,
    _unit_visits,
    unit_tasks,
)
from planning.replan.windows import _Window
from planning.stl.signals import steps as to_steps
from planning.trajectory import TaskVisit, VehicleTrajectory

log = logging.getLogger(__name__)


class _SingleDrone:
    """Single-drone replans (a part of :class:`Replanner`)."""

    def replan(self, req: ReplanRequest) -> ReplanResult:
        """Replan one drone (see the module docstring); never raises for an infeasible case,
        returns before ``req.deadline`` and, when the optimiser misses it or finds nothing,
        falls back to the checked minimum-jerk rejoin before holding."""
        t0 = time.perf_counter()
        m = self.mission
        vid = req.vehicle_id
        k_s = int(req.splice_step)
        lim = self.limits(vid, req.caps)
        deadline = (req.deadline if req.deadline is not None
                    else t0 + self.settings.single_budget) - self._guard()
        state = req.state.clipped(lim, m.ts)
        others = self._others(req)
        attempts: list[str] = []
        solve_time = 0.0
        hit = False

        def done(out: ReplanResult) -> ReplanResult:
            out.solve_time, out.total_time = solve_time, time.perf_counter() - t0
            out.attempts, out.hit_deadline, out.limits = attempts, hit or out.hit_deadline, lim
            return out

        if k_s >= m.timing.steps - 1:
            return done(self._hold(req, state, others, t0, 0.0, ["too late in the mission"],
                                   "the mission is over", lim))
        windows = self.windows(req, state, lim)
        violated = self.violated_at_start(vid, state.p, k_s, others)
        if violated:
            attempts.append("the state at the splice violates " + ", ".join(
                f"{k} (ρ {r:+.2f})" for k, r in violated.items()) + ": recovering")
        fallback = (self._min_jerk(req, state, others, lim, attempts, windows)
                    if self.settings.max_anchors > 0 else None)
        if fallback is not None and fallback.robustness >= m.planner.margin:
            # the optimiser starts from this very correction and stops at exact ρ >= ζ
            return done(fallback)
        # without a checked correction in hand the answer at the deadline may be a hold: it is
        # made (braking trajectory, exact safety check) before the search, so handing it over
        # at the deadline costs nothing (made after it, it made a loaded machine's hold late)
        hold = (self._hold(req, state, others, t0, 0.0, [], "", lim)
                if fallback is None else None)
        # in flight (a deadline given) the search for a better correction than the checked
        # minimum-jerk one in hand is capped: past ~0.1 s that one beats a later optimum.
        # Without one in hand the search goes on to the deadline: the alternative is a hold
        search = deadline
        if (fallback is not None and req.deadline is not None
                and self.settings.search_budget is not None):
            search = min(deadline, t0 + self.settings.search_budget)
        for w in windows:
            if time.perf_counter() >= search:
                hit = True
                attempts.append(f"{w.note}: skipped, deadline")
                break
            res, t_solve, note, stopped = self._rejoin(req, w, state, others, lim, search,
                                                       violated)
            solve_time += t_solve
            hit = hit or stopped
            attempts.append(note)
            if res is not None:
                return done(res)
        if fallback is not None:
            return done(fallback)
        if self.settings.rest_of_mission and k_s < m.timing.steps - self.n_home:
            # mid-task (no rejoin can leave the tasks to the plan) the rest of the mission is
            # the correction, and gets the whole time to the deadline
            mid_task = not any(not w.units for w in windows)
            until = deadline if mid_task else search
            if time.perf_counter() < until:
                res, t_solve, note, stopped = self._rest(req, state, others, lim, until,
                                                         violated)
                solve_time += t_solve
                hit = hit or stopped
                attempts.append(note)
                if res is not None:
                    return done(res)
            else:
                hit = True
                attempts.append("rest of mission: skipped, deadline")
        why = "no replanned trajectory passed the checks"
        if hold is None:
            return done(self._hold(req, state, others, t0, solve_time, attempts, why, lim))
        return done(replace(hold, solve_time=solve_time, attempts=attempts,
                            message=f"{vid}: holds position ({why})"))

    def _guess_window(self, ref: VehicleTrajectory, k_s: int, n: int,
                      state: DroneState) -> StateGuess:
        """The reference's samples k_s..k_s+n plus the smoothest correction that takes the
        offset (p₀ − p*, v₀ − v*, a₀ − a*) at k_s to zero at k_s + n (:func:`correction`):
        exactly the dynamics of eq. 5, so the solver starts feasible and trackable."""
        idx = np.minimum(np.arange(k_s, k_s + n + 1), len(ref.t) - 1)
        i0 = idx[0]
        dp, dv, da = correction(self.mission.ts, n, state.p - ref.p[i0], state.v - ref.v[i0],
                                state.a - ref.a[i0])
        return StateGuess(ref.p[idx] + dp, ref.v[idx] + dv, ref.a[idx] + da)

    def _min_jerk(self, req: ReplanRequest, state: DroneState,
                  others: Mapping[str, np.ndarray], lim: Limits,
                  attempts: list[str], windows: Sequence[_Window] = ()) -> ReplanResult | None:
        """The minimum-jerk rejoin (:func:`correction`) at the earliest rejoin time that keeps
        ``lim`` and the exact ws/obs/dis specs, trying up to ``fallback_windows`` rejoin times
        from the first candidate to the latest that leaves every task to the reference, then
        the ``windows`` that serve tasks on the way (accepted only if the exact ρ of each of
        those tasks is > 0 on the corrected samples); None if there is none."""
        m = self.mission
        ts = m.ts
        vid = req.vehicle_id
        ref = req.references[vid]
        k_s = int(req.splice_step)
        k_min = k_s + max(1, to_steps(self.settings.min_window, ts))
        served, home_k = self._served(req)
        limit = min([e - n for _s, e, n, _u in served] + [home_k, len(ref.t) - 1])
        candidates: list[tuple[int, tuple[str, ...]]] = []
        if limit >= k_min:
            starts = [s for s, _e, _n, _u in served if s >= k_min]
            first = min(max(min(starts + [limit]), k_min), limit)
            count = max(1, self.settings.fallback_windows)
            candidates += [(k, ()) for k in sorted({int(round(x))
                                                    for x in np.linspace(first, limit, count)})]
        else:
            attempts.append("minimum-jerk rejoin: none leaves the tasks to the plan")
        candidates += [(w.k_end, tuple(w.units)) for w in windows
                       if w.units and w.k_end < len(ref.t)]
        if not candidates:
            return None
        tried = 0
        for k_e, units in candidates:
            n = k_e - k_s
            g = self._guess_window(ref, k_s, n, state)
            p, v, a = g.p, g.v, g.a
            if not self.within(v, a, lim):
                continue
            tried += 1
            spec = self.window_spec([vid], k_s, n, others, units)
            by_spec = spec.robustness_by_spec({vid: p})
            safety, task_rho = self.split(by_spec)
            where = f"minimum-jerk rejoin at t={k_e * ts:.2f} s" + (
                f" serving {', '.join(units)}" if units else "")
            if units and (not task_rho or min(task_rho.values()) <= 0):
                attempts.append(f"{where}: tasks not met {_worst(task_rho)}")
                continue
            ok, recovering = self.recovery(vid, p, spec, safety)
            if not ok:
                attempts.append(f"{where}: unsafe {_worst(safety)}")
                continue
            traj = _splice_samples(ref, k_s, p[:-1], v[:-1], a[:-1])
            rho = min([recovering.get(k, r) for k, r in safety.items()]
                      + list(task_rho.values()))
            attempts.append(f"{where}: ok (ρ {rho:+.3f}"
                            + (f", recovering {', '.join(recovering)}" if recovering else "")
                            + ")")
            return ReplanResult(
                vid, "rejoined", traj, k_s, k_s * ts, k_e * ts, units, rho, safety, by_spec,
                0.0, 0.0, "min_jerk",
                f"{vid}: rejoins its plan at t={k_e * ts:.2f} s (minimum-jerk correction"
                + (f" serving {', '.join(units)}" if units else "")
                + (f", restoring {', '.join(recovering)}" if recovering else "") + ")",
                method="min_jerk", recovering=recovering)
        attempts.append(f"minimum-jerk rejoin: none of {len(candidates)} rejoin times safe "
                        f"({len(candidates) - tried} outside the limits)")
        return None

    def _rejoin(self, req: ReplanRequest, w: _Window, state: DroneState,
                others: Mapping[str, np.ndarray], lim: Limits, deadline: float,
                violated: Mapping[str, float] | None = None
                ) -> tuple[ReplanResult | None, float, str, bool]:
        m = self.mission
        ts = m.ts
        vid = req.vehicle_id
        ref = req.references[vid]
        k_s, k_e = int(req.splice_step), int(w.k_end)
        n = k_e - k_s
        tasks = tuple(w.units)
        b = self.bucket(n)
        if tasks:
            # a window serving tasks: the drone's bucket solver with all its units (each
            # switched on or off by its activation parameter, task windows starting after the
            # pinned prefix), built ahead; beyond the buckets one of this very length
            n_b, pad, built_for = (n, 0, tasks) if b is None else (b, b - n,
                                                                    self.servable([vid]))
        else:
            if b is None:
                return None, 0.0, f"{w.note}: window of {n} steps beyond the buckets", False
            n_b, pad, built_for = b, b - n, ()
        entry = self._lazy([vid], n_b, list(others), built_for)
        initial, pins, g = _pad_prefix(state, self._guess_window(ref, k_s, n, state), pad, ts)
        fixed = {o: _window_positions(arr, k_s, n, pad) for o, arr in others.items()}
        target = reference_state(ref, k_e)
        try:
            recover, grace = self._recover_params(violated, pad)
            sol = self._solve(entry, {vid: g}, {vid: initial}, {vid: lim}, fixed,
                              {vid: (target.p, target.v)}, {vid: pins}, deadline,
                              active=tasks if tasks else None, first_start=pad if tasks else 0,
                              recover=recover, grace_steps=grace)
        except Exception as exc:  # noqa: BLE001 - a solver failure is an infeasible window
            log.warning("replan %s: solver failed: %s", vid, exc)
            return None, 0.0, f"{w.note}: solver error {exc}", False
        if sol is None:
            return None, 0.0, f"{w.note}: solver busy until the deadline", True
        t_check = time.perf_counter()
        try:
            return self._checked_rejoin(req, w, sol, pad, others, lim, target)
        finally:
            self._note_check(time.perf_counter() - t_check)

    def _guard(self) -> float:
        """Wall s kept before a deadline to check a result and hand it over: the settings'
        guard, or 1.5x the slowest of the last checks of a solved window when that is longer
        (a loaded machine slows the exact checks down), at most 0.1 s."""
        recent = getattr(self, "_check_walls", ())
        return min(max(self.settings.guard, 1.5 * max(recent, default=0.0)), 0.1)

    def _note_check(self, seconds: float) -> None:
        walls = self.__dict__.setdefault("_check_walls", [])
        walls.append(float(seconds))
        del walls[:-20]

    def _checked_rejoin(self, req: ReplanRequest, w: _Window, sol, pad: int,
                        others: Mapping[str, np.ndarray], lim: Limits, target: DroneState
                        ) -> tuple[ReplanResult | None, float, str, bool]:
        """The exact checks of a solved rejoin window (gap, limits, tasks, safety)."""
        m = self.mission
        ts = m.ts
        vid = req.vehicle_id
        ref = req.references[vid]
        k_s, k_e = int(req.splice_step), int(w.k_end)
        n = k_e - k_s
        tasks = tuple(w.units)
        stopped = sol.status == "Stopped_At_Deadline"
        p, v, a = sol.p[vid][pad:], sol.v[vid][pad:], sol.a[vid][pad:]
        gap_p = float(np.abs(p[-1] - target.p).max())
        gap_v = float(np.abs(v[-1] - target.v).max())
        tol = self.settings.rejoin_tolerance
        note = (f"{w.note}: rejoin at t={k_e * ts:.2f} s, {n} steps, {sol.status}, "
                f"{sol.solve_time * 1000:.0f} ms")
        if not (np.all(np.isfinite(p)) and gap_p <= tol and gap_v <= tol):
            return None, sol.solve_time, note + f", no rejoin (gap {gap_p:.3f} m)", stopped
        if not self.within(v, a, lim):
            return None, sol.solve_time, note + ", outside the limits", stopped
        spec = self.window_spec([vid], k_s, n, others, tasks)
        by_spec = spec.robustness_by_spec({vid: p})
        safety, task_rho = self.split(by_spec)
        if task_rho and min(task_rho.values()) <= 0:
            return None, sol.solve_time, note + f", tasks not met {_worst(task_rho)}", stopped
        ok, recovering = self.recovery(vid, p, spec, safety)
        if not ok:
            return None, sol.solve_time, note + f", unsafe {_worst(safety)}", stopped
        traj = _splice_samples(ref, k_s, p[:-1], v[:-1], a[:-1])
        rho = spec.robustness({vid: p})
        return ReplanResult(
            vid, "rejoined", traj, k_s, k_s * ts, k_e * ts, tuple(w.units), rho, safety,
            by_spec, sol.solve_time, 0.0, sol.status,
            f"{vid}: rejoins its plan at t={k_e * ts:.2f} s ({w.note})",
            hit_deadline=stopped, recovering=recovering), sol.solve_time, note, stopped

    def _recover_params(self, violated: Mapping[str, float] | None, pad: int
                        ) -> tuple[dict[str, float], int]:
        """Optimiser lifts (slack − ρ(0)) of the violated safety specs and the grace samples
        (the pinned prefix and the recovery time)."""
        if not violated:
            return {}, 0
        slack = self.settings.recovery_slack
        r = to_steps(self.settings.recovery_time, self.mission.ts)
        return {k: slack - v for k, v in violated.items()}, pad + r + 1

    def _rest(self, req: ReplanRequest, state: DroneState, others: Mapping[str, np.ndarray],
              lim: Limits, deadline: float, violated: Mapping[str, float] | None = None
              ) -> tuple[ReplanResult | None, float, str, bool]:
        """Replan the rest of the drone's mission over [t_s, T_N] with its remaining tasks."""
        m = self.mission
        ts = m.ts
        vid = req.vehicle_id
        ref = req.references[vid]
        k_s = int(req.splice_step)
        n = m.timing.steps - k_s
        left = [self.units[u] for u in req.route if u in self.units and u not in req.done]
        units = tuple(u.id for u in left)
        n_b = self.mission_bucket(n)
        pad = n_b - n
        entry = self._lazy([vid], n_b, list(others), self.servable([vid]), home=True,
                           options=self.settings.mission_options)
        scoped, relaxed = self.scoped(_sides(left))
        visits = _unit_visits(scoped, unit_tasks(left))
        g = route_guess(relaxed, relaxed.vehicle(vid), visits, n, origin=state.p,
                        v_origin=state.v, limits=lim)
        initial, pins, g = _pad_prefix(state, g, pad, ts)
        fixed = {o: _window_positions(arr, k_s, n, pad) for o, arr in others.items()}
        try:
            recover, grace = self._recover_params(violated, pad)
            sol = self._solve(entry, {vid: g}, {vid: initial}, {vid: lim}, fixed, None,
                              {vid: pins}, deadline, active=units, first_start=pad,
                              recover=recover, grace_steps=grace)
        except Exception as exc:  # noqa: BLE001
            log.warning("replan %s (rest of mission): solver failed: %s", vid, exc)
            return None, 0.0, f"rest of mission: solver error {exc}", False
        if sol is None:
            return None, 0.0, "rest of mission: solver busy until the deadline", True
        stopped = sol.status == "Stopped_At_Deadline"
        p, v, a = sol.p[vid][pad:], sol.v[vid][pad:], sol.a[vid][pad:]
        note = (f"rest of mission: {n} steps, tasks {list(units)}, {sol.status}, "
                f"{sol.solve_time * 1000:.0f} ms")
        if not np.all(np.isfinite(p)):
            return None, sol.solve_time, note + ", no solution", stopped
        if not self.within(v, a, lim):
            return None, sol.solve_time, note + ", outside the limits", stopped
        spec = self.window_spec([vid], k_s, n, others, units, home=True)
        by_spec = spec.robustness_by_spec({vid: p})
        safety, task_rho = self.split(by_spec)
        ok, recovering = self.recovery(vid, p, spec, safety)
        if not ok:
            return None, sol.solve_time, note + f", unsafe {_worst(safety)}", stopped
        visits = visits_from_solution(m, spec, {vid: p}, k_s * ts)[vid]
        yaw = self._heading(ref, k_s, v, visits)
        traj = _splice_samples(ref, k_s, p, v, a, hold_after=True, yaw=yaw)
        rho = spec.robustness({vid: p})
        missing = sorted(k for k, r in task_rho.items() if r <= 0)
        msg = (f"{vid}: cannot rejoin its plan; replanned the rest of its mission "
               f"({', '.join(units) or 'home only'})")
        if missing:
            msg += f"; not satisfied: {', '.join(missing)}"
        return ReplanResult(vid, "rest_of_mission", traj, k_s, k_s * ts, None, units, rho,
                            safety, by_spec, sol.solve_time, 0.0, sol.status, msg,
                            visits=visits, hit_deadline=stopped, recovering=recovering
                            ), sol.solve_time, note, stopped

    def _heading(self, ref: VehicleTrajectory, k_s: int, v: np.ndarray,
                 visits: Sequence[TaskVisit], blend: float = 1.0) -> np.ndarray:
        """ψ of a new segment from k_s (:func:`planning.heading.plan_heading`), blended over
        ``blend`` s from the reference's ψ at k_s so the heading does not jump."""
        ts = self.mission.ts
        t = (k_s + np.arange(len(v))) * ts
        psi0 = float(ref.yaw[min(k_s, len(ref.yaw) - 1)])
        psi = plan_heading(self.mission, t, v, visits, initial=psi0)
        gap = float(np.arctan2(np.sin(psi0 - psi[0]), np.cos(psi0 - psi[0])))
        w = np.clip(1.0 - np.arange(len(v)) * ts / blend, 0.0, 1.0)
        return np.arctan2(np.sin(psi + gap * w), np.cos(psi + gap * w))

    def hold_trajectory(self, ref: VehicleTrajectory, k_s: int, state: DroneState,
                        limits: Limits) -> VehicleTrajectory:
        """Brake each axis within ``limits`` to rest from ``state`` at k_s, then hover."""
        ts = self.mission.ts
        k_end = max(len(ref.t) - 1, k_s + 1)
        n = k_end - k_s
        p = np.empty((n + 1, 3))
        v = np.empty((n + 1, 3))
        a = np.zeros((n + 1, 3))
        p[0], v[0] = state.p, state.v
        for k in range(n):
            # decelerate towards rest: −v/Ts, within the axis's bounds (asymmetric allowed)
            a[k] = np.clip(-v[k] / ts, limits.acceleration.lo, limits.acceleration.hi)
            p[k + 1] = p[k] + ts * v[k] + 0.5 * ts * ts * a[k]
            v[k + 1] = v[k] + ts * a[k]
        return _splice_samples(_extend(ref, k_end), k_s, p, v, a, hold_after=True)

    def _hold(self, req: ReplanRequest, state: DroneState, others: Mapping[str, np.ndarray],
              t0: float, solve_time: float, attempts: list[str], why: str,
              lim: Limits | None = None) -> ReplanResult:
        m = self.mission
        vid = req.vehicle_id
        lim = lim or self.limits(vid, req.caps)
        k_s = int(req.splice_step)
        traj = self.hold_trajectory(req.references[vid], k_s, state, lim)
        n = len(traj.t) - 1 - k_s
        _ok, safety = self.check_safety(vid, traj.p[k_s:], k_s, others) if n >= 1 else (False,
                                                                                          {})
        return ReplanResult(vid, "hold", traj, k_s, k_s * m.ts, None, (), math.nan, safety,
                            dict(safety), solve_time, time.perf_counter() - t0, "hold",
                            f"{vid}: holds position ({why})", attempts, method="hold")

