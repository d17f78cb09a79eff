"""The replanner's solvers: built once per shape, warmed, and solved by a deadline."""

from __future__ import annotations

import atexit
import logging
import math
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planning.assignment import AssignmentError, assign_tasks
from planning.mission import Limits, Mission
from planning.optimizer import (
    NLPSolution,
    OptimizerOptions,
    StateGuess,
    TrajectoryOptimizer,
    cache_graph,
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


@dataclass(frozen=True)
class SolverShape:
    """What a solver is built for: planned drones, N, fixed drones (sorted), unit ids, the
    home spec, which option set (``"window"``: ``ReplanSettings.options``, ``"mission"``:
    ``mission_options``) and whether its drones have presence parameters (``presence``: one
    solver for every loss set, see :class:`~planning.optimizer.TrajectoryOptimizer`).
    Picklable: it names a solver in another process too."""

    vehicle_ids: tuple[str, ...]
    steps: int
    fixed_ids: tuple[str, ...]
    tasks: tuple[str, ...] = ()
    home: bool = False
    kind: str = "window"
    presence: bool = False


@dataclass(frozen=True)
class PrepareStep:
    """One step of :meth:`Replanner.prepare`: ``group`` is ``"vehicle <id>"`` (its replanning
    solvers), ``"reassignment"`` (the one reassignment solver, with presence parameters, that
    serves every loss), ``"loss <id>"`` (without presence parameters: the reassignment after
    losing it) or ``"later"`` (built after the rest: the shorter horizons, used later in the
    mission, and the warm-ups)."""

    group: str
    label: str
    run: Callable[[], Any]
    shape: SolverShape | None = None  # the solver it builds (None: a warm-up, the MILP)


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

    def shape(self, vehicle_ids: Sequence[str], steps: int, fixed_ids: Sequence[str],
              tasks: Sequence[str] = (), home: bool = False,
              options: OptimizerOptions | None = None, presence: bool = False
              ) -> SolverShape:
        """The :class:`SolverShape` of these arguments (``options``: the settings' ``options``
        or ``mission_options``, by identity)."""
        kind = "mission" if options is self.settings.mission_options else "window"
        return SolverShape(tuple(vehicle_ids), int(steps), tuple(sorted(fixed_ids)),
                           tuple(tasks), bool(home), kind, bool(presence))

    def reassignment_shape(self, survivors: Sequence[str], lost: Sequence[str],
                           steps: int) -> SolverShape:
        """The solver of a reassignment over ``steps``: with ``presence_reassignment`` the
        one solver of every drone with presence parameters (any loss set), else the
        survivors' own with the lost drones fixed."""
        opts = self.settings.mission_options
        if self.settings.presence_reassignment:
            every = list(self.mission.vehicle_ids)
            return self.shape(every, steps, [], self.servable(every), True, opts, True)
        return self.shape(survivors, steps, lost, self.servable(survivors), True, opts)

    def canonical(self, shape: SolverShape) -> tuple[SolverShape, dict[str, str]]:
        """(the shape whose solver serves ``shape``, real → canonical vehicle ids).

        A one-drone window without tasks or home (the rejoin buckets) has only ws, obs and dis
        sub-specs, which are the same for every drone (one workspace, one obstacle set, one
        Γ_dis; limits and states are arguments of the solve): one solver per bucket serves
        every drone, the drone in the first slot and the fixed drones in the next, in order."""
        if len(shape.vehicle_ids) != 1 or shape.tasks or shape.home:
            return shape, {}
        ids = list(self.mission.vehicle_ids)
        planned = ids[0]
        fixed = tuple(sorted(ids[1:1 + len(shape.fixed_ids)]))
        if len(fixed) != len(shape.fixed_ids):
            return shape, {}
        rename = {shape.vehicle_ids[0]: planned, **dict(zip(shape.fixed_ids, fixed,
                                                              strict=True))}
        return replace(shape, vehicle_ids=(planned,), fixed_ids=fixed), rename

    def solver(self, vehicle_ids: Sequence[str] | SolverShape, steps: int = 0,
               fixed_ids: Sequence[str] = (), tasks: Sequence[str] = (), home: bool = False,
               options: OptimizerOptions | None = None) -> _Solver:
        """The optimiser for this shape (built on first use, via ``get_optimizer``'s cache;
        a shared one for the window buckets, see :meth:`canonical`). ``tasks``: unit ids
        (targets, blade sides); every one has an activation parameter, so a solver built with
        all of a drone's units serves any subset of them. The first argument may be a
        :class:`SolverShape`."""
        shape = vehicle_ids if isinstance(vehicle_ids, SolverShape) else self.shape(
            vehicle_ids, steps, fixed_ids, tasks, home, options)
        shape, _ = self.canonical(shape)
        with self._lock:
            entry = self._solvers.get(shape)
            if entry is None:
                entry = self._solvers[shape] = _Solver()
        if entry.opt is None:
            with entry.lock:
                if entry.opt is None:
                    t0 = time.perf_counter()
                    opts = (self.settings.mission_options if shape.kind == "mission"
                            else self.settings.options)
                    entry.opt = get_optimizer(
                        self.mission, vehicle_ids=shape.vehicle_ids, task_ids=shape.tasks,
                        steps=shape.steps, fixed_ids=shape.fixed_ids, weighted=self.weighted,
                        safety=True, home=shape.home, options=opts, presence=shape.presence)
                    entry.build_time = time.perf_counter() - t0
        return entry

    def _lazy(self, vehicle_ids: Sequence[str], steps: int, fixed_ids: Sequence[str],
              tasks: Sequence[str] = (), home: bool = False,
              options: OptimizerOptions | None = None) -> SolverShape:
        """The shape to solve on (its solver is got, or built, when the solve runs)."""
        return self.shape(vehicle_ids, steps, fixed_ids, tasks, home, options)

    def ready(self, vehicle_ids: Sequence[str] | SolverShape, steps: int = 0,
              fixed_ids: Sequence[str] = (), tasks: Sequence[str] = (), home: bool = False,
              options: OptimizerOptions | None = None) -> bool:
        """Whether the solver of this shape is built (by :meth:`prepare` or an earlier use)."""
        shape = vehicle_ids if isinstance(vehicle_ids, SolverShape) else self.shape(
            vehicle_ids, steps, fixed_ids, tasks, home, options)
        with self._lock:
            entry = self._solvers.get(self.canonical(shape)[0])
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
        replan needs (:meth:`prepare_steps`, in order). A call that needs a solver not built
        yet builds it itself (waited for by its deadline only). Returns the seconds spent."""
        t0 = time.perf_counter()
        for step in self.prepare_steps(vehicle_ids, fixed, warm, attrition):
            step.run()
        return time.perf_counter() - t0

    def prepare_steps(self, vehicle_ids: Sequence[str],
                      fixed: Mapping[str, Sequence[str]] | None = None, warm: bool = True,
                      attrition: bool | None = None) -> list[PrepareStep]:
        """The solvers a flight needs, most needed first: per drone (group ``vehicle <id>``)
        the window buckets (others: ``fixed[vid]``, default the other vehicles; shared by
        every drone, :meth:`canonical`) and its rest-of-mission solver over the longest
        horizon; unless ``attrition`` is False, the reassignment solver over the longest
        horizon (all units with activation parameters): one with presence parameters for
        every loss (``reassignment``), or without them one per loss (``loss <id>``) — what a
        replan or a loss at the start of the mission uses. Then (``later``)
        the shorter horizons, which only a replan or a loss later in the mission uses, each
        drone's window buckets with its tasks (``task_windows``: a replan in the middle of a
        task), a one-task MILP and, with ``warm``, a first solve of each window and rest
        solver."""
        m = self.mission
        attrition = self.settings.prebuild_attrition if attrition is None else attrition
        horizons = sorted({self.mission_bucket(int(math.ceil(f * m.timing.steps)))
                           for f in self.settings.mission_buckets}, reverse=True)
        mission_opts = self.settings.mission_options

        def around(vid: str) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
            others = list(fixed[vid]) if fixed and vid in fixed else [
                v for v in vehicle_ids if v != vid]
            start = np.asarray(m.vehicle(vid).start, float)
            held = {o: np.asarray(m.vehicle(o).start, float)[None] for o in others}
            return others, start, held

        def build(shape: SolverShape, starts: Mapping[str, np.ndarray] | None = None,
                  held: Mapping[str, np.ndarray] | None = None) -> Callable[[], Any]:
            if starts is None or held is None:
                return lambda: self.solver(shape)
            return lambda: self._warm(self.solver(shape), starts, held, True)

        first: list[PrepareStep] = []
        later: list[PrepareStep] = []
        for vid in vehicle_ids:
            others, start, held = around(vid)
            group = f"vehicle {vid}"
            mine = self.servable([vid])
            for n in sorted(self.settings.buckets):
                shape = self.shape([vid], n, others)
                first.append(PrepareStep(group, f"window {n}", build(shape), shape))
                if warm:
                    later.append(PrepareStep("later", f"warm {vid} window {n}",
                                             build(shape, {vid: start}, held)))
                if mine and self.settings.task_windows:
                    # the windows that serve tasks on the way (a push in the middle of one)
                    tw = self.shape([vid], n, others, mine)
                    later.append(PrepareStep("later", f"{vid} task window {n}", build(tw),
                                             tw))
            if self.settings.rest_of_mission:
                for i, n in enumerate(horizons):
                    shape = self.shape([vid], n, others, mine, True, mission_opts)
                    (first if i == 0 else later).append(
                        PrepareStep(group if i == 0 else "later", f"rest of mission {n}",
                                    build(shape), shape))
                    if warm:
                        later.append(PrepareStep("later", f"warm {vid} rest {n}",
                                                 build(shape, {vid: start}, held)))
        if attrition and len(vehicle_ids) > 1 and self.settings.presence_reassignment:
            for i, n in enumerate(horizons):
                shape = self.reassignment_shape(vehicle_ids, (), n)
                (first if i == 0 else later).append(PrepareStep(
                    "reassignment" if i == 0 else "later", f"reassignment {n}", build(shape),
                    shape))
        elif attrition and len(vehicle_ids) > 1:
            for i, n in enumerate(horizons):
                for lost in vehicle_ids:
                    survivors = [v for v in vehicle_ids if v != lost]
                    # built, not warmed: a first solve costs ~0.07 s more, the warm-up
                    # of every loss x bucket more than that at flight start
                    shape = self.shape(survivors, n, [lost], self.servable(survivors), True,
                                       mission_opts)
                    (first if i == 0 else later).append(PrepareStep(
                        f"loss {lost}" if i == 0 else "later", f"reassignment {n}",
                        build(shape), shape))
        if warm and self.units and vehicle_ids:
            later.insert(0, PrepareStep("later", "MILP", lambda: self._warm_milp(vehicle_ids)))
        return first + later

    def cache_graphs(self, vehicle_ids: Sequence[str] | None = None,
                     on_step: Callable[[int, int, PrepareStep, bool], None] | None = None
                     ) -> int:
        """Put the NLP graph of every solver :meth:`prepare_steps` builds into the on-disk
        cache (:func:`planning.optimizer.cache_graph`, no IPOPT instance), so that a flight of
        this mission loads them (what ``executor plan`` leaves beside the plan). ``on_step``:
        (index, total, step, built now) after each. Returns how many were built now."""
        ids = list(vehicle_ids or self.mission.vehicle_ids)
        steps = [s for s in self.prepare_steps(ids, warm=False) if s.shape is not None]
        built = 0
        seen: set[SolverShape] = set()
        for i, step in enumerate(steps):
            shape = self.canonical(step.shape)[0]  # type: ignore[arg-type]
            now = False
            if shape not in seen:
                seen.add(shape)
                opts = (self.settings.mission_options if shape.kind == "mission"
                        else self.settings.options)
                now = cache_graph(self.mission, vehicle_ids=shape.vehicle_ids,
                                  task_ids=shape.tasks, steps=shape.steps,
                                  fixed_ids=shape.fixed_ids, weighted=self.weighted,
                                  safety=True, home=shape.home, options=opts,
                                  presence=shape.presence)
                built += int(now)
            if on_step is not None:
                on_step(i + 1, len(steps), step, now)
        return built

    def _warm_milp(self, vehicle_ids: Sequence[str]) -> None:
        """A one-task MILP (HiGHS's first call loads it)."""
        m = self.mission
        unit = next(iter(self.units.values()))
        capable = [v for v in vehicle_ids if m.vehicle(v).can_serve(unit.requires)]
        if capable:
            try:
                assign_tasks(self.relaxed, vehicle_ids=capable[:1], task_ids=[unit.task],
                             limits=self.settings.milp_limits)
            except AssignmentError as exc:
                log.debug("MILP warm-up: %s", exc)

    def _warm(self, entry: _Solver, starts: Mapping[str, np.ndarray],
              fixed: Mapping[str, np.ndarray], warm: bool) -> None:
        """Solve ``entry`` once from hovering at ``starts`` (a few iterations)."""
        if not warm or entry.warm:
            return
        with entry.lock:
            opt = entry.opt
            assert opt is not None
            k_len = opt.steps + 1
            # a shared window solver: the drone in its first slot, the others in order
            starts = dict(zip(opt.vehicle_ids, starts.values(), strict=False))
            held = dict(zip(opt.fixed_ids, (fixed[o] for o in sorted(fixed)), strict=False))
            guess = {v: StateGuess(np.repeat(np.asarray(p, float)[None], k_len, 0),
                                   np.zeros((k_len, 3)), np.zeros((k_len, 3)))
                     for v, p in starts.items()}
            try:
                opt.solve(guess, fixed_positions=held,
                          deadline=time.perf_counter() + 0.2)
            except Exception as exc:  # noqa: BLE001 - a warm-up failure only costs latency
                log.debug("warm-up solve failed: %s", exc)
            entry.warm = True

    def _solve(self, shape: SolverShape, guess: Mapping[str, StateGuess],
               initial: Mapping[str, tuple[np.ndarray, np.ndarray]],
               limits: Mapping[str, Limits], fixed: Mapping[str, np.ndarray],
               final: Mapping[str, tuple[Any, Any]] | None,
               pins: Mapping[str, list[tuple[int, Any, Any, Any]]],
               deadline: float | None = None, active: Collection[str] | None = None,
               first_start: int = 0, stop_at_exact: float | None = None,
               recover: Mapping[str, float] | None = None, grace_steps: int = 0,
               absent: Mapping[str, Any] | None = None) -> NLPSolution | None:
        """``TrajectoryOptimizer.solve`` on the solver of ``shape`` with pinned samples (k, p,
        v, a; None = free), the ``active`` units and the ``deadline``; None if there is no
        result by the deadline. With a worker process (:attr:`remote`) the solve runs there
        (its own interpreter: this one is never held by it) and is waited for by the deadline
        (+ ``solve_grace``) only; else :meth:`solve_here`."""
        kwargs = dict(guess=guess, initial=initial, limits=limits, fixed=fixed, final=final,
                      pins=pins, deadline=deadline, active=active, first_start=first_start,
                      stop_at_exact=stop_at_exact, recover=recover, grace_steps=grace_steps)
        if absent:
            kwargs["absent"] = dict(absent)
        remote = getattr(self, "remote", None)
        if remote is not None:
            if deadline is not None and time.perf_counter() >= deadline:
                return None
            wait = None if deadline is None else deadline + self.settings.solve_grace
            return remote.solve(shape, kwargs, wait)
        return self.solve_here(shape, **kwargs)

    def solve_here(self, shape: SolverShape, guess: Mapping[str, StateGuess],
                   initial: Mapping[str, tuple[np.ndarray, np.ndarray]],
                   limits: Mapping[str, Limits], fixed: Mapping[str, np.ndarray],
                   final: Mapping[str, tuple[Any, Any]] | None,
                   pins: Mapping[str, list[tuple[int, Any, Any, Any]]],
                   deadline: float | None = None, active: Collection[str] | None = None,
                   first_start: int = 0, stop_at_exact: float | None = None,
                   recover: Mapping[str, float] | None = None, grace_steps: int = 0,
                   absent: Mapping[str, Any] | None = None) -> NLPSolution | None:
        """:meth:`_solve` in this process. With a deadline the whole call — building the
        solver if it is not ready (e.g. still being built by :meth:`prepare`), waiting for it
        if another call uses it, solving — runs on a thread and this call waits for it until
        the deadline (+ ``solve_grace``) only: IPOPT stops itself at the deadline (its
        iteration callback), but a first iteration, a factorisation, a solver being built or a
        solver that does not keep its deadline cannot make the replan late. Whatever comes
        back later is dropped (the solver stays locked until it is done, so later calls skip
        it). A shared window solver (:meth:`canonical`) gets the drones renamed in and out."""
        canon, rename = self.canonical(shape)
        back = {c: r for r, c in rename.items()}

        def ren(d: Mapping[str, Any] | None) -> Any:
            return None if d is None else {rename.get(k, k): v for k, v in d.items()}

        def ren_spec(name: str) -> str:
            return ".".join(rename.get(part, part) for part in name.split("."))

        if rename:
            guess, initial, limits, fixed = ren(guess), ren(initial), ren(limits), ren(fixed)
            final, pins = ren(final), ren(pins)
            recover = {ren_spec(k): v for k, v in (recover or {}).items()}

        def run(until: float | None) -> NLPSolution | None:
            ent = self.solver(canon)
            opt = ent.opt
            assert opt is not None
            timeout = -1.0 if until is None else max(0.0, until - time.perf_counter())
            if not ent.lock.acquire(timeout=timeout):
                return None
            try:
                sol = opt.solve(guess, initial=initial, limits=limits, fixed_positions=fixed,
                                fixed_start_step=0, final=final, pins=pins, deadline=until,
                                active=active, first_start=first_start,
                                stop_at_exact=stop_at_exact, recover=recover,
                                grace_steps=grace_steps, absent=absent)
            finally:
                ent.lock.release()
            if back:
                sol.p, sol.v, sol.a = ({back.get(k, k): x for k, x in d.items()}
                                       for d in (sol.p, sol.v, sol.a))
            return sol

        if deadline is None:
            return run(None)
        if time.perf_counter() >= deadline:
            return None
        return _call_by(deadline + self.settings.solve_grace, run, deadline)


#: solve threads still running (:func:`_call_by`): joined at exit (see :func:`_join_solves`)
_LIVE: set[threading.Thread] = set()
_LIVE_LOCK = threading.Lock()


def _join_solves(timeout: float = 10.0) -> None:
    """Wait (at most ``timeout`` s in all) for the solve threads still running: a thread
    still in IPOPT when the interpreter finalizes is unwound by force, which aborts the
    process (exit 134, ``FATAL: exception not rethrown``). Each solve stops itself at its
    deadline or IPOPT's ``max_cpu_time``, so this wait is short."""
    end = time.monotonic() + timeout
    with _LIVE_LOCK:
        live = list(_LIVE)
    for th in live:
        th.join(max(0.0, end - time.monotonic()))


atexit.register(_join_solves)


def _call_by(wait_until: float, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on a daemon worker thread, waited for until ``wait_until``
    (``time.perf_counter()``): its value, or None if it is not back by then (it goes on and its
    value is dropped; the thread is joined at exit); its exception is raised here."""
    box: dict[str, Any] = {}
    done = threading.Event()

    def work() -> None:
        try:
            box["value"] = fn(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["error"] = exc
        finally:
            done.set()
            with _LIVE_LOCK:
                _LIVE.discard(threading.current_thread())

    th = threading.Thread(target=work, name="replan-solve", daemon=True)
    with _LIVE_LOCK:
        _LIVE.add(th)
    th.start()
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


