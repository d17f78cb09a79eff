"""The replanner's solvers: built once per shape, warmed, and solved by a deadline."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from planning.assignment import AssignmentError, assign_tasks
from planning.mission import Limits, Mission
from planning.optimizer import (
    NLPSolution,
    OptimizerOptions,
    StateGuess,
    TrajectoryOptimizer,
    get_optimizer,
)
from planning.replan.units import (
    relaxed_mission,
)

log = logging.getLogger(__name__)


class _Solver:
    """A cached optimiser and the lock that serialises its use."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.opt: TrajectoryOptimizer | None = None
        self.build_time = 0.0
        self.warm = False




class _Solvers:
    """Solver cache, buckets and deadline-bounded solves (a part of :class:`Replanner`)."""

    # ---- solvers -----------------------------------------------------------------------------
    def scoped(self, sides: Sequence[str] = ()) -> tuple[Mission, Mission]:
        """(mission, relaxed mission) whose blades that have a side in ``sides`` keep only
        those sides (for the MILP, whose blade node is one task, and the route guesses)."""
        key = tuple(sorted(sides))
        with self._lock:
            out = self._scopes.get(key)
        if out is not None:
            return out
        wanted = set(key)
        blades = []
        for b in self.mission.blades:
            keep = tuple(s for s in b.sides if s.id in wanted)
            blades.append(b.model_copy(update={"sides": keep}) if keep else b)
        m = self.mission.model_copy(update={"blades": tuple(blades)})
        out = (m, relaxed_mission(m))
        with self._lock:
            self._scopes[key] = out
        return out

    def solver(self, vehicle_ids: Sequence[str], steps: int, fixed_ids: Sequence[str],
               tasks: Sequence[str] = (), home: bool = False,
               options: OptimizerOptions | None = None, sides: Sequence[str] = ()) -> _Solver:
        """The optimiser for this shape (built on first use, via ``get_optimizer``'s cache).
        ``tasks``: unit ids (targets, blade sides); every one has an activation parameter, so
        a solver built with all of a drone's units serves any subset of them. ``sides`` is
        accepted for compatibility (side ids may be given in ``tasks``)."""
        opts = options or self.settings.options
        task_ids = tuple(tasks) + tuple(s for s in sides if s not in tasks)
        key = (tuple(vehicle_ids), int(steps), tuple(sorted(fixed_ids)), task_ids, home, id(opts))
        with self._lock:
            entry = self._solvers.get(key)
            if entry is None:
                entry = self._solvers[key] = _Solver()
        if entry.opt is None:
            with entry.lock:
                if entry.opt is None:
                    t0 = time.perf_counter()
                    entry.opt = get_optimizer(
                        self.mission, vehicle_ids=tuple(vehicle_ids), task_ids=task_ids,
                        steps=int(steps), fixed_ids=tuple(sorted(fixed_ids)),
                        weighted=self.weighted, safety=True, home=home, options=opts)
                    entry.build_time = time.perf_counter() - t0
        return entry

    def _lazy(self, vehicle_ids: Sequence[str], steps: int, fixed_ids: Sequence[str],
              tasks: Sequence[str] = (), home: bool = False,
              options: OptimizerOptions | None = None) -> Callable[[], _Solver]:
        """:meth:`solver` for this shape, called when the solve runs (on its worker)."""
        def get() -> _Solver:
            return self.solver(vehicle_ids, steps, fixed_ids, tasks, home=home, options=options)
        return get

    def ready(self, vehicle_ids: Sequence[str], steps: int, fixed_ids: Sequence[str],
              tasks: Sequence[str] = (), home: bool = False,
              options: OptimizerOptions | None = None) -> bool:
        """Whether the solver of this shape is built (by :meth:`prepare` or an earlier use)."""
        opts = options or self.settings.options
        key = (tuple(vehicle_ids), int(steps), tuple(sorted(fixed_ids)), tuple(tasks), home,
               id(opts))
        with self._lock:
            entry = self._solvers.get(key)
        return entry is not None and entry.opt is not None

    def bucket(self, steps: int) -> int | None:
        """The smallest bucket length >= ``steps`` (None beyond the largest)."""
        for b in sorted(self.settings.buckets):
            if b >= steps:
                return b
        return None

    def mission_bucket(self, steps: int) -> int:
        """The smallest rest-of-mission horizon bucket >= ``steps`` (at most N)."""
        n = self.mission.timing.steps
        for f in sorted(self.settings.mission_buckets):
            b = max(int(math.ceil(f * n)), self.n_home + 2)
            if b >= steps:
                return min(b, n)
        return n

    def servable(self, vehicle_ids: Sequence[str]) -> tuple[str, ...]:
        """Unit ids (mission order) that at least one of ``vehicle_ids`` may serve."""
        m = self.mission
        return tuple(u for u, unit in self.units.items()
                     if any(m.vehicle(v).can_serve(unit.requires) for v in vehicle_ids))

    def prepare(self, vehicle_ids: Sequence[str], fixed: Mapping[str, Sequence[str]] | None = None,
                warm: bool = True, attrition: bool | None = None) -> float:
        """Build (and, with ``warm``, solve once: IPOPT's first call allocates) every solver a
        replan needs, at flight start, most needed first: each drone's window buckets (others:
        ``fixed[vid]``, default the other vehicles); a one-task MILP; unless ``attrition`` is
        False, the reassignment solvers for the loss of any one drone (survivors, all their
        units with activation parameters), the longest horizon of every loss first (a loss
        early in the flight needs it; measured with 6 drones: 14.6 s of the 20.7 s); then the
        rest-of-mission buckets. A call that needs a solver not built yet builds it itself
        (waited for by its deadline only). Returns the seconds spent."""
        t0 = time.perf_counter()
        m = self.mission
        attrition = self.settings.prebuild_attrition if attrition is None else attrition
        horizons = sorted({self.mission_bucket(int(math.ceil(f * m.timing.steps)))
                           for f in self.settings.mission_buckets}, reverse=True)

        def around(vid: str) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
            others = list(fixed[vid]) if fixed and vid in fixed else [
                v for v in vehicle_ids if v != vid]
            start = np.asarray(m.vehicle(vid).start, float)
            held = {o: np.asarray(m.vehicle(o).start, float)[None] for o in others}
            return others, start, held

        for vid in vehicle_ids:
            others, start, held = around(vid)
            for n in sorted(self.settings.buckets):
                self._warm(self.solver([vid], n, others), {vid: start}, held, warm)
        if warm and self.units and vehicle_ids:
            unit = next(iter(self.units.values()))
            capable = [v for v in vehicle_ids if m.vehicle(v).can_serve(unit.requires)]
            if capable:
                try:
                    assign_tasks(self.relaxed, vehicle_ids=capable[:1], task_ids=[unit.task],
                                 limits=self.settings.milp_limits)
                except AssignmentError as exc:
                    log.debug("MILP warm-up: %s", exc)
        if attrition and len(vehicle_ids) > 1:
            for n in horizons:
                for lost in vehicle_ids:
                    survivors = [v for v in vehicle_ids if v != lost]
                    # built, not warmed: a first solve costs ~0.07 s more, the warm-up
                    # of every loss x bucket more than that at flight start
                    self.solver(survivors, n, [lost], self.servable(survivors), home=True,
                                options=self.settings.mission_options)
        if self.settings.rest_of_mission:
            for vid in vehicle_ids:
                others, start, held = around(vid)
                mine = self.servable([vid])
                for n in sorted(horizons):
                    entry = self.solver([vid], n, others, mine, home=True,
                                        options=self.settings.mission_options)
                    self._warm(entry, {vid: start}, held, warm)
        return time.perf_counter() - t0

    def _warm(self, entry: _Solver, starts: Mapping[str, np.ndarray],
              fixed: Mapping[str, np.ndarray], warm: bool) -> None:
        """Solve ``entry`` once from hovering at ``starts`` (a few iterations)."""
        if not warm or entry.warm:
            return
        with entry.lock:
            opt = entry.opt
            assert opt is not None
            k_len = opt.steps + 1
            guess = {v: StateGuess(np.repeat(np.asarray(p, float)[None], k_len, 0),
                                   np.zeros((k_len, 3)), np.zeros((k_len, 3)))
                     for v, p in starts.items() if v in opt.vehicle_ids}
            try:
                opt.solve(guess, fixed_positions={o: fixed[o] for o in opt.fixed_ids},
                          deadline=time.perf_counter() + 0.2)
            except Exception as exc:  # noqa: BLE001 - a warm-up failure only costs latency
                log.debug("warm-up solve failed: %s", exc)
            entry.warm = True

    def _solve(self, entry: _Solver | Callable[[], _Solver], guess: Mapping[str, StateGuess],
               initial: Mapping[str, tuple[np.ndarray, np.ndarray]],
               limits: Mapping[str, Limits], fixed: Mapping[str, np.ndarray],
               final: Mapping[str, tuple[Any, Any]] | None,
               pins: Mapping[str, list[tuple[int, Any, Any, Any]]],
               deadline: float | None = None, active: Collection[str] | None = None,
               first_start: int = 0, stop_at_exact: float | None = None,
               recover: Mapping[str, float] | None = None, grace_steps: int = 0
               ) -> NLPSolution | None:
        """``TrajectoryOptimizer.solve`` with pinned samples (k, p, v, a; None = free), the
        ``active`` units and the ``deadline``; None if there is no result by the deadline.

        ``entry`` is the solver or a function that gets (builds) it. With a deadline the whole
        call — building the solver if it is not ready (e.g. still being built by
        :meth:`prepare`), waiting for it if another call uses it, solving — runs on a worker
        thread and this call waits for it until the deadline (+ ``solve_grace``) only: IPOPT
        stops itself at the deadline (its iteration callback), but a first iteration, a
        factorisation, a solver being built or a solver that does not keep its deadline cannot
        make the replan late. Whatever comes back later is dropped (the solver stays locked
        until it is done, so later calls skip it)."""

        def run(until: float | None) -> NLPSolution | None:
            ent = entry() if callable(entry) else entry
            opt = ent.opt
            assert opt is not None
            timeout = -1.0 if until is None else max(0.0, until - time.perf_counter())
            if not ent.lock.acquire(timeout=timeout):
                return None
            try:
                return opt.solve(guess, initial=initial, limits=limits, fixed_positions=fixed,
                                 fixed_start_step=0, final=final, pins=pins, deadline=until,
                                 active=active, first_start=first_start,
                                 stop_at_exact=stop_at_exact, recover=recover,
                                 grace_steps=grace_steps)
            finally:
                ent.lock.release()

        if deadline is None:
            return run(None)
        if time.perf_counter() >= deadline:
            return None
        return _call_by(deadline + self.settings.solve_grace, run, deadline)



def _call_by(wait_until: float, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on a daemon worker thread, waited for until ``wait_until``
    (``time.perf_counter()``): its value, or None if it is not back by then (it goes on and its
    value is dropped); its exception is raised here."""
    box: dict[str, Any] = {}
    done = threading.Event()

    def work() -> None:
        try:
            box["value"] = fn(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["error"] = exc
        finally:
            done.set()

    threading.Thread(target=work, name="replan-solve", daemon=True).start()
    if not done.wait(max(0.0, wait_until - time.perf_counter())):
        log.info("replan: a solve was not back by its deadline: dropped")
        return None
    if "error" in box:
        raise box["error"]
    return box.get("value")


def _with_stop(options: OptimizerOptions, target: float) -> OptimizerOptions:
    """``options`` stopping at exact ρ >= ``target`` (unless they already stop somewhere)."""
    if not hasattr(options, "stop_at_exact") or options.stop_at_exact is not None:
        return options
    return replace(options, stop_at_exact=target)


