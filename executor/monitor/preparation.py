"""The replanner made ready before the mission clock starts, and the drag estimates frozen
while a vehicle is being corrected.

At attach (before the vehicles are even connected) the monitor starts the replanner's worker
process (:mod:`planning.replan.worker`) and asks it for the flight's solvers in the order they
are needed (:meth:`planning.replan.Replanner.prepare_steps`): per vehicle its replanning
solvers, the reassignment solver (one for every loss: presence parameters), then the rest.
Connect, preflight, arming and the transit to the first samples overlap the build; the
flight's start condition ``replanner`` (``Flight.add_start_condition``) holds the fleet at its
first samples until the vehicle groups and the reassignment group are done, with the progress
as its detail ("solvers 2/3 vehicles, reassignment building"). Each vehicle's group done is an
event ``replan_prepared`` (vehicle, seconds since attach), all of them one more (no vehicle).
Meanwhile this process imports and runs the cheap part once (a minimum-jerk correction with
its exact checks), so that the first correction in flight costs what the others do.

Drag (:class:`vehicles.drag.DragEstimator`): a vehicle pushed off its reference by a gust or
a shove is not lagging because of drag; adapting k then drives it to a bound. From the moment
a replan of a vehicle is triggered (a deviation beyond η, a forecast, a hold) its estimate is
frozen (``freeze(reason)``), and it is thawed once the vehicle is back within η/2 of its
reference with no replan under way or hold in force.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


class _Preparation:
    """Solver preparation, the start condition and the drag freeze (a part of
    :class:`executor.monitor.monitor.Monitor`)."""

    # ---- preparation ---------------------------------------------------------------------------
    def _start_preparation(self) -> None:
        """Start the worker and the build (replanning on), or say once that there is none."""
        opts = self.options
        self._prep_lock = threading.Lock()
        self._prep_t0 = time.perf_counter()
        self._prep_done: dict[str, float] = {}
        self._prep_failed: str | None = None
        vids = list(self.mission.vehicle_ids)
        # the groups the clock waits for: every vehicle's, and the reassignment solver (one
        # with presence parameters for every loss, or one per loss without them)
        presence = getattr(self.replanner.settings, "presence_reassignment", False)
        self._prep_groups = [f"vehicle {v}" for v in vids] + (
            (["reassignment"] if presence else [f"loss {v}" for v in vids])
            if len(vids) > 1 else [])
        if not opts.replan:
            self.prepared.set()
            self._event("replan_off", "flying without a replanner (--no-replan): deviations "
                        "and losses are reported, never corrected", level="warning")
            return
        add = getattr(self.flight, "add_start_condition", None)
        if opts.prebuild and opts.wait_for_solvers and add is not None:
            add("replanner", self._ready_check)
        # not daemons: a thread still in native code (first-call imports, solver builds) when
        # the interpreter finalizes is unwound by force, which aborts the process (exit 134,
        # "FATAL: exception not rethrown"); the monitor joins them on close, and the
        # interpreter waits for them on any other way out
        th = threading.Thread(target=self._warm_here, name="replan-warm-here", daemon=False)
        th.start()
        self._threads.append(th)
        if opts.worker:
            try:
                remote = self.replanner.start_worker(
                    on_progress=self._on_prepare_progress,
                    initializer=opts.worker_initializer, nice=opts.worker_nice)
            except Exception as exc:  # noqa: BLE001 - no worker: solve in this process
                log.exception("monitor: cannot start the replanning worker")
                self._event("replan_worker", f"replanning worker not started ({exc}): the "
                            "solvers run in the executor's process", level="warning")
                remote = None
            if remote is not None and opts.prebuild:
                self.prepare_started = time.monotonic()
                remote.prepare(vids, attrition=True)
                return
        if opts.prebuild:
            th = threading.Thread(target=self._prepare_here, name="replan-prebuild",
                                  daemon=False)
            th.start()
            self._threads.append(th)
        else:
            self.prepared.set()

    def _prepare_here(self) -> None:
        """Without a worker: the same steps on this thread (each step's progress reported)."""
        t0 = time.perf_counter()
        steps = self.replanner.prepare_steps(self.mission.vehicle_ids, attrition=True)
        for i, step in enumerate(steps):
            if self._stop.is_set():
                return
            t1 = time.perf_counter()
            error = None
            try:
                step.run()
            except Exception as exc:  # noqa: BLE001 - that solver builds on demand
                log.exception("monitor: preparing %s %s", step.group, step.label)
                error = str(exc)
            self._on_prepare_progress({
                "group": step.group, "label": step.label,
                "seconds": time.perf_counter() - t1, "elapsed": time.perf_counter() - t0,
                "index": i + 1, "total": len(steps), "error": error,
                "last_of_group": i + 1 == len(steps) or steps[i + 1].group != step.group})

    def _on_prepare_progress(self, report: dict[str, Any]) -> None:
        """One preparation step done (the worker's reader thread)."""
        if self._stop.is_set() or not report.get("last_of_group"):
            return
        group = str(report["group"])
        took = time.perf_counter() - self._prep_t0
        with self._prep_lock:
            self._prep_done[group] = took
            all_done = all(g in self._prep_done for g in self._prep_groups)
        kind, _, vid = group.partition(" ")
        try:
            if kind == "vehicle":
                self._event("replan_prepared", f"{vid}: replanning solvers ready in "
                            f"{took:.2f} s", vehicle=vid, prepare_time=took, group=group)
            elif kind == "loss":
                log.info("monitor: reassignment solver for the loss of %s ready in %.2f s",
                         vid, took)
            elif kind == "reassignment":
                log.info("monitor: reassignment solver (every loss) ready in %.2f s", took)
            if all_done and not self.prepared.is_set():
                self.prepare_time = took
                self.prepare_window = (getattr(self, "prepare_started", time.monotonic()
                                               - took), time.monotonic())
                self.prepared.set()
                self._event("replan_prepared", f"replanning and reassignment solvers ready "
                            f"in {took:.2f} s", prepare_time=took)
            if group == "later":
                log.info("monitor: every replanning solver built (%.2f s)", took)
        except Exception:  # noqa: BLE001 - a log problem must not stop the monitor
            log.debug("monitor: replan_prepared event", exc_info=True)

    def _ready_check(self) -> tuple[bool, str]:
        """The flight's start condition ``replanner``: (ready, progress)."""
        remote = self.replanner.remote
        if self.options.worker and remote is not None and not remote.alive \
                and not self.prepared.is_set():
            if self._prep_failed is None:
                self._prep_failed = "the replanning worker ended"
                self._event("replan_worker", "the replanning worker ended before its solvers "
                            "were ready: flying on with the minimum-jerk corrections only",
                            level="error")
            return True, self._prep_failed
        with self._prep_lock:
            done = set(self._prep_done)
        vehicles = [g for g in self._prep_groups if g.startswith("vehicle ")]
        losses = [g for g in self._prep_groups if g.startswith("loss ")]
        n_v = sum(g in done for g in vehicles)
        n_l = sum(g in done for g in losses)
        detail = f"solvers {n_v}/{len(vehicles)} vehicles"
        if losses:
            detail += f", {n_l}/{len(losses)} loss cases"
        if "reassignment" in self._prep_groups:
            detail += (", reassignment ready" if "reassignment" in done
                       else ", reassignment building")
        return self.prepared.is_set(), detail

    def _warm_here(self) -> None:
        """One minimum-jerk correction with its exact checks in this process (imports,
        first-call costs), from each vehicle's plan at a third of the mission."""
        from planning.replan import DroneState, ReplanRequest, reference_state

        try:
            vid = self.mission.vehicle_ids[0]
            ref = self.references[vid]
            k = max(1, self.mission.timing.steps // 3)
            st = reference_state(ref, k)
            state = DroneState(st.p + np.array([0.3, 0.0, 0.0]), st.v, st.a, k * self.ts)
            req = ReplanRequest(vid, state, k, dict(self.references), self.routes[vid],
                                deadline=time.perf_counter() + 5.0)
            self.replanner._min_jerk(req, state, self.replanner._others(req),
                                     self.replanner.limits(vid), [])
            self.replanner.warm_corrections()
        except Exception:  # noqa: BLE001 - only a warm-up
            log.debug("monitor: warm-up correction", exc_info=True)

    # ---- drag ----------------------------------------------------------------------------------
    def _estimator(self, vid: str) -> Any:
        return getattr(self.flight, "drag", {}).get(vid)

    def _freeze_drag(self, vid: str, reason: str) -> None:
        """Freeze ``vid``'s drag estimate (once until thawed) with the reason."""
        if not self.options.freeze_drag or vid in self._drag_frozen:
            return
        est = self._estimator(vid)
        freeze = getattr(est, "freeze", None)
        if freeze is None:
            return
        try:
            freeze(reason)
        except Exception:  # noqa: BLE001 - the estimator's business
            log.debug("monitor: freeze drag of %s", vid, exc_info=True)
            return
        k = float(getattr(est, "k", math.nan))
        self._drag_frozen[vid] = k
        self._event("drag_frozen", f"{vid}: drag estimate frozen at k={k:.3f} ({reason})",
                    vehicle=vid, k=k, reason=reason)

    def _thaw_drag(self, vid: str, dev: float) -> None:
        """Thaw ``vid``'s drag estimate: back within η/2, no replan under way, no hold."""
        if vid not in self._drag_frozen or dev > 0.5 * self.threshold:
            return
        with self._lock:
            if vid in self._busy or vid in self._resume or self._fleet_pending:
                return
        est = self._estimator(vid)
        thaw = getattr(est, "thaw", None)
        k = self._drag_frozen.pop(vid)
        if thaw is None:
            return
        try:
            thaw()
        except Exception:  # noqa: BLE001
            log.debug("monitor: thaw drag of %s", vid, exc_info=True)
            return
        self._event("drag_thawed", f"{vid}: drag estimate adapting again from k={k:.3f} "
                    f"(back within {0.5 * self.threshold:.2f} m of its plan)", vehicle=vid, k=k)
