"""The replanner: single-drone replanning and attrition reassignment for one mission."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from planning.mission import Limits, Mission
from planning.replan.attrition import _Attrition
from planning.replan.checks import _Checks
from planning.replan.corrections import _correction_map
from planning.replan.latency import LatencyModel
from planning.replan.requests import (
    AutopilotLimits,
    ReplanSettings,
)
from planning.replan.single import _SingleDrone
from planning.replan.solvers import _Solver, _Solvers, _with_stop
from planning.replan.units import (
    relaxed_mission,
    task_units,
)
from planning.replan.windows import _Windows
from planning.replan.worker import ProgressCallback, ReplanWorker
from planning.stl.signals import steps as to_steps

log = logging.getLogger(__name__)


class Replanner(_Solvers, _Checks, _Windows, _SingleDrone, _Attrition):
    """Single-drone event-triggered replanning and attrition reassignment for one mission.

    Thread-safe: different drones may be replanned from different threads; one solver is used
    by one call at a time (a call that cannot get it before its deadline does without it).

    Flight side, in order (see the report in the README): at flight start ``set_caps`` per
    vehicle (its autopilot's limits) and ``prepare`` (pre-builds and warms every solver a
    replan or a reassignment needs); on a deviation ``latency.splice("single", ...)`` → a
    :class:`ReplanRequest` with that splice step and deadline → :meth:`replan` →
    ``latency.observe("single", seconds, result.hit_deadline)``; on a loss the same with
    ``"attrition"``, :class:`AttritionRequest` and :meth:`reassign`.
    """

    def __init__(self, mission: Mission, settings: ReplanSettings | None = None,
                 latency: LatencyModel | None = None) -> None:
        self.mission = mission
        self.settings = settings or ReplanSettings()
        if self.settings.stop_at_margin:
            # eq. 5 asks ρ̃ >= ζ; maximising ρ past the margin ζ only makes the trajectory
            # bang-bang (harder to track). The solver starts from the smooth correction of the
            # plan (or the primitives' route) and stops as soon as the exact ρ reaches ζ.
            zeta = mission.planner.margin
            self.settings = replace(self.settings, options=_with_stop(self.settings.options, zeta),
                                    mission_options=_with_stop(self.settings.mission_options,
                                                               zeta))
        self.latency = latency or LatencyModel()
        self.relaxed = relaxed_mission(mission)
        self.units = task_units(mission)
        self.weighted = mission.weights is not None
        self._lock = threading.Lock()
        self._solvers: dict[tuple[Any, ...], _Solver] = {}
        self._scopes: dict[tuple[str, ...], tuple[Mission, Mission]] = {(): (mission,
                                                                             self.relaxed)}
        self._caps: dict[str, AutopilotLimits] = {}
        self.n_home = min(to_steps(mission.timing.home_hold, mission.ts), mission.timing.steps)
        #: the worker process that builds and solves (None: this process does)
        self.remote: ReplanWorker | None = None

    # ---- worker process ----------------------------------------------------------------------
    def start_worker(self, on_progress: ProgressCallback | None = None,
                     initializer: Callable[[], None] | None = None,
                     nice: int = 0) -> ReplanWorker:
        """Move the heavy work (solver builds, NLP solves, reassignments) to a worker process
        of its own (:mod:`planning.replan.worker`); this replanner keeps the cheap part (the
        minimum-jerk correction, the exact checks, the hold). :meth:`close` ends it."""
        if self.remote is None:
            self.remote = ReplanWorker(self.mission, self.settings, on_progress=on_progress,
                                       initializer=initializer, nice=nice)
            with self._lock:
                caps = dict(self._caps)
            for vid, cap in caps.items():
                self.remote.set_caps(vid, cap)
        return self.remote

    def close(self) -> None:
        """End the worker process, if any (joined; idempotent)."""
        remote, self.remote = self.remote, None
        if remote is not None:
            remote.close()

    def warm_corrections(self) -> float:
        """Solve the minimum-jerk correction's map G_n (:func:`correction`) for every window
        length n = 1..N of the mission once, here (the flight side's process: the correction is
        computed there), so that no correction in flight pays a first solve. Returns the
        seconds spent (~0.1 s for N = 260)."""
        t0 = time.perf_counter()
        for n in range(1, self.mission.timing.steps + 1):
            _correction_map(float(self.mission.ts), n)
        return time.perf_counter() - t0

    # ---- limits ------------------------------------------------------------------------------
    def set_caps(self, vehicle_id: str, caps: AutopilotLimits | None) -> None:
        """The autopilot limits of ``vehicle_id`` (None: forget them)."""
        self.mission.vehicle(vehicle_id)  # KeyError for an unknown vehicle
        with self._lock:
            if caps is None:
                self._caps.pop(vehicle_id, None)
            else:
                self._caps[vehicle_id] = caps
        if self.remote is not None:
            self.remote.set_caps(vehicle_id, caps)

    def limits(self, vehicle_id: str, caps: AutopilotLimits | None = None) -> Limits:
        """The limits a replan of ``vehicle_id`` keeps: its relaxed limits (paper §4.3: v^, a^)
        within its autopilot's (``caps``, else those of :meth:`set_caps`)."""
        lim = self.mission.vehicle(vehicle_id).replan_limits
        caps = caps or self._caps.get(vehicle_id)
        return caps.cap(lim) if caps is not None else lim
