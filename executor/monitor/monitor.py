"""The mission monitor: vehicle status on the bus, event-triggered replanning, attrition (#6).

Wiring (``executor fly`` / ``executor dry-run``)::

    add_monitor_arguments(parser)                  # --bus, --no-replan, --lost-timeout
    monitor = attach_from_args(flight, plan, args)  # before flight.run()
    try:
        result = flight.run()
    finally:
        monitor.close()

or, with a bus of your own, ``attach(flight, plan, bus, MonitorOptions(...))``.

What it does
------------
* **Publishes** (flight tick callback, every tick: 1/Ts in vehicle time, >= 5 Hz) each
  vehicle's status (:func:`executor.bus.bus.status_from_state`, ``t_mission`` = the time of the
  position sample, progress from the route and the flown positions, plan version), every flight
  event (mode changes, failsafes, link, replans, losses, task completions) and every new
  trajectory (``publish_plan``; the initial ones at attach).
* **Reads vehicle states from the bus** (:class:`executor.bus.bus.StatusCache` and a status
  subscription), never from in-process objects, like any other ground station would.
* **Tasks done** are decided from the flown positions with the definition ``executor analyze``
  uses (:class:`planning.task_service.ServiceTracker`): a target when the first drone stayed
  strictly inside its box for the dwell T_ins on the mission grid (eq. 3e), a blade side when it
  stayed in the coverage box at stand-off Γ_bla ± ε for T_bla (eq. 3f); so the monitor and the
  analysis agree on who served what.
* **Only its own statuses, checked against MAVLink** (issue 11): the monitor reads the statuses
  its own bus published (``own=True``: the bus's HMAC tag, which no other process can forge or
  replay), and before acting on one cross-checks it against the flight's own MAVLink state of
  that vehicle (:func:`executor.bus.bus.status_contradicts`); a status that contradicts the link is
  logged (event ``bus_status_rejected``, once per vehicle until they agree again) and ignored.
* **Trigger** (paper §4.3): ‖p̃_d(t_k) − p*_d(t_k)‖ > η (``mission.safety.replan_threshold``),
  p̃ the bus position at its sample time t_k, p* the drone's current reference. A replan of d
  runs on a worker thread (never on the tick thread, never two for one drone), in the order
  :mod:`planning.replan` documents: ``timing = replanner.latency.splice("single", now, Ts, K)``
  (the splice step t_s and the wall deadline by which the result must be in hand), d's state
  predicted at t_s, ``replanner.replan(ReplanRequest(..., splice_step=timing.splice_step,
  deadline=timing.deadline))`` (it returns by the deadline: the optimised correction, else the
  checked minimum-jerk one, else a hold), spliced at t_s
  (:meth:`executor.flight.flight.Flight.splice`),
  ``replanner.latency.observe("single", latency, res.hit_deadline)``; published and logged
  (flight-log event ``replan`` with ``deviation``, ``latency``, ``result``, ``method``
  (optimised / min_jerk / hold), ``hit_deadline``, ``recovering``, ``limits``,
  ``deadline_slack`` (wall s the result was in hand before its deadline), ``robustness``,
  ``trigger``, ...). While the condition holds it replans again once the splice has taken
  effect. A result that fails the exact safety check is never flown: the drone holds (brakes
  and hovers) and retries every ``hold_retry`` s.
* **Forecast trigger** (issue 15 §3): besides ‖p̃ − p*‖ > η, every ``forecast_every`` s the
  drone's best-fit lag behind its reference is measured and its remaining sub-specifications
  (tasks of its route not done yet, its home hold) are evaluated on the flown samples followed
  by the reference delayed by that lag (:mod:`executor.monitor.prediction`); one predicted to fall
  to
  ρ <= 0 while the reference satisfies it triggers a single-drone replan now (trigger text
  ``forecast: …``, event fields ``predicted`` and ``lag``), at most once per sub-specification
  per ``forecast_cooldown`` s.
* **Splice time** t_s = now + K·(min(L, cap) + margin) + 2 Ts with L a high quantile
  (``latency_quantile``) of the measured replan latencies of that kind (the replanner's one
  :class:`planning.replan.LatencyModel`, ``replanner.latency``), not the median; the replanner
  is given the deadline 1.5 Ts before t_s and keeps it, so a splice is never late.
* **At flight start** (``prebuild``) :meth:`planning.replan.Replanner.prepare` builds every
  window, rest-of-mission and reassignment (loss of any one drone) solver on a background
  thread; a replan or a loss before it is done waits for a solver by its deadline only (the
  replanner falls back to the checked minimum-jerk / MILP-route correction).
* **Only while the executor flies the mission**: the flight's own expectation of each vehicle
  (:meth:`executor.flight.flight.Flight.expectation`) is the source of truth. A vehicle the executor
  holds or lands (Ctrl-C, abort, the final landing) is never "out of offboard control", never
  lost, never replanned; once the flight is ``aborting`` nothing is replanned or reassigned.
* **Attrition**: a vehicle is lost when its position on the bus is older than
  ``lost_timeout`` (nothing arrives from it: link cut, crash), its heartbeat is older than the
  loss timeout its own heartbeat rate sets (PX4 sends 1 Hz whatever is asked: 2.5 intervals,
  :meth:`vehicles.link.MavLink.loss_timeout`), its status stops, or it leaves offboard control
  / disarms (failsafe, pilot) during the mission. It is marked lost (event
  ``vehicle_lost``; the flight stops streaming to it) and the survivors get the remaining tasks
  (:meth:`planning.replan.Replanner.reassign`) from their references' states at one t_s, so
  they switch without stopping or jumping; dropped tasks are reported (event ``tasks_dropped``
  with ``tasks`` and ``reasons``). The reassignment gets ``latency.splice("attrition", ...)``'s
  deadline too (:class:`planning.replan.AttritionRequest` ``deadline=``); should it still come
  back late it is spliced later if the new plans are within ``late_tolerance`` of the old
  references there, else redone once.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from executor.bus.bus import Bus, BusError, status_contradicts, status_from_state, validate_endpoint
from executor.bus.messages import BusEvent, Progress, TrajectoryMessage, VehicleStatus
from executor.monitor.prediction import best_lag, forecast_specs
from planning.mission import Mission
from planning.replan import (
    AttritionRequest,
    AttritionResult,
    DroneState,
    LatencyModel,
    Replanner,
    ReplanRequest,
    ReplanResult,
    ReplanSettings,
    SpliceTiming,
    reference_state,
    route_units,
    service_window,
)
from planning.replan import AutopilotLimits as AutopilotCaps
from planning.task_service import ServiceTracker
from planning.trajectory import Plan, VehicleTrajectory

log = logging.getLogger(__name__)

# flight-event kind -> bus event kind (others keep their kind: the set is open)
_BUS_KIND = {
    "mode": "mode_change",
    "offboard_lost": "failsafe",
    "link_ok": "link_restored",
    "mission_start": "mission_started",
    "mission_end": "mission_done",
}
_SEVERITY = {"debug": "info", "info": "info", "warning": "warning", "error": "error",
             "critical": "critical", "fatal": "critical"}


class MonitorArgumentError(ValueError):
    """A bad monitor option; ``str()`` is one line naming the option."""


@dataclass
class MonitorOptions:
    """Knobs of the monitor (times in mission / vehicle seconds unless said otherwise)."""

    replan: bool = True  # False: publish, track and mark losses, but never replan
    lost_timeout: float = 1.5  # s without a position / heartbeat / status -> lost
    threshold: float | None = None  # η (m), default mission.safety.replan_threshold
    status_every: int = 1  # publish every n-th streamer tick
    replan_latency: float = 0.3  # first guess of a single-drone replan (wall s)
    attrition_latency: float = 1.0  # first guess of a reassignment (wall s)
    late_tolerance: float = 0.2  # m: a late reassignment is spliced later if it is this close
    latency_margin: float = 0.05  # wall s added to the expected latency
    settle: float = 0.1  # s after a splice before the trigger is evaluated again
    hold_retry: float = 1.0  # s between replans of a holding drone
    prebuild: bool = True  # build the one-drone solvers in the background at attach
    latency_quantile: float = 0.95  # of the measured latencies, for the splice time
    forecast: bool = True  # replan when a sub-specification is forecast to fail
    forecast_every: float = 0.25  # s of mission time between forecasts of one drone
    forecast_window: float = 2.0  # s of flown samples the lag is fitted on
    forecast_cooldown: float = 2.0  # s before the same sub-specification triggers again
    forecast_max_lag: float = 2.0  # s
    predict_omega: float = 1.3  # rad/s: closed-loop tracking of the streamed reference
    settings: ReplanSettings = field(default_factory=ReplanSettings)


# ---- tasks done from the flown positions ------------------------------------------------------

#: Which task units the fleet has served, from the flown positions: the one definition
#: ``executor analyze`` uses too (:class:`planning.task_service.ServiceTracker`: a unit is
#: served by the first drone whose run of grid samples inside it reaches its dwell / sweep
#: time, eq. 3e/3f), fed with (vehicle, t, p) samples in time order per vehicle.
TaskTracker = ServiceTracker


# ---- records ------------------------------------------------------------------------------------


@dataclass
class ReplanRecord:
    """One replan as the monitor saw it (also logged as a ``replan`` event)."""

    vehicle: str
    trigger: str
    deviation: float | None
    t_trigger: float  # mission time
    result: str  # rejoined | rest_of_mission | hold | reassigned | late | superseded | ...
    latency: float  # wall s from the trigger to the splice (or to the decision)
    splice_time: float | None
    robustness: float | None
    plan_version: int | None
    message: str = ""


@dataclass
class _Trigger:
    vehicle: str
    deviation: float
    t_mission: float
    wall: float
    reason: str
    resume: bool = False
    fields: dict[str, Any] = field(default_factory=dict)


# ---- the monitor --------------------------------------------------------------------------------


class Monitor:
    """Publishes, watches and replans one flight (see the module docstring)."""

    def __init__(self, flight: Any, plan: Plan, bus: Bus,
                 options: MonitorOptions | None = None, owns_bus: bool = False) -> None:
        if bus is None:
            raise ValueError("the monitor reads vehicle states from the bus: it needs one")
        self.flight = flight
        self.plan = plan
        self.mission: Mission = plan.mission
        self.bus = bus
        self.options = options or MonitorOptions()
        self._owns_bus = owns_bus
        m = self.mission
        self.ts = m.ts
        self.speedup = float(getattr(getattr(flight, "clock", None), "speedup", 1.0))
        self.threshold = (self.options.threshold if self.options.threshold is not None
                          else m.safety.replan_threshold)
        # the one latency model of the flight side: the replanner's (splice times, deadlines)
        self.replanner = Replanner(m, self.options.settings, latency=LatencyModel(
            prior={"single": self.options.replan_latency,
                   "attrition": self.options.attrition_latency}))
        self.latency = self.replanner.latency
        self.tracker = ServiceTracker(m, on_done=self._task_done)
        # mission time of the operator's first interrupt: no task is served after it (the
        # drones hold and land; the analysis evaluates up to it too)
        self._interrupted_at: float | None = None
        k_end = m.timing.steps
        self.references: dict[str, VehicleTrajectory] = {
            vid: _on_grid(plan.trajectories[vid], self.ts, k_end) for vid in m.vehicle_ids}
        # only tasks of the mission can be tracked (a hand-made plan may name others)
        self.routes: dict[str, list[str]] = {
            vid: [u for u in route_units(plan.assignment.get(vid, [])) if u in self.tracker.units]
            for vid in m.vehicle_ids}
        self.plan_version = int(plan.version)
        self.versions: dict[str, int] = dict.fromkeys(m.vehicle_ids, self.plan_version)
        self.lost: dict[str, str] = {}
        self.lost_positions: dict[str, np.ndarray] = {}
        self.records: list[ReplanRecord] = []
        # only what this very bus published (HMAC-tagged): a forged status is never read
        self.cache = bus.status_cache(own=True)
        self._rejected: dict[str, str] = {}  # vehicle -> why its bus status was ignored
        self._history: dict[str, collections.deque[tuple[float, np.ndarray]]] = {
            vid: collections.deque(maxlen=32) for vid in m.vehicle_ids}
        self._lock = threading.RLock()
        self._busy: set[str] = set()
        self._quiet_until: dict[str, float] = dict.fromkeys(m.vehicle_ids, -math.inf)
        self._resume: dict[str, VehicleTrajectory] = {}  # holding drones: the plan to rejoin
        self._fleet_pending = 0
        n_grid = k_end + 1
        self._flown: dict[str, np.ndarray] = {vid: np.full((n_grid, 3), np.nan)
                                              for vid in m.vehicle_ids}
        self._flown_last: dict[str, int] = dict.fromkeys(m.vehicle_ids, -1)
        self._next_forecast: dict[str, float] = dict.fromkeys(m.vehicle_ids, -math.inf)
        self._forecast_quiet: dict[tuple[str, str], float] = {}
        self._limits_applied = False
        self._windows: dict[tuple[str, int], list[tuple[int, int, str]]] = {}
        self._out: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="replan")
        self._fleet = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reassign")
        self._threads: list[threading.Thread] = []
        self._tick_count = 0
        self._warned_publish = False
        # for flights without Flight.expectation(): the offboard mode of each vehicle
        self._offboard = {vid: getattr(getattr(d, "autopilot", None), "offboard_mode", None)
                          for vid, d in getattr(flight, "drivers", {}).items()}
        self.prepared = threading.Event()
        self.prepare_time: float | None = None  # wall s Replanner.prepare took
        # (start, end) of Replanner.prepare in time.monotonic() (the clock the mocks'
        # --setpoint-log stamps receptions with: the stream's gaps meanwhile can be measured)
        self.prepare_window: tuple[float, float] | None = None
        self._started = False

    # ---- life cycle ----------------------------------------------------------------------------
    def start(self) -> Monitor:
        """Register the flight hooks, subscribe, start the threads (idempotent)."""
        if self._started:
            return self
        self._started = True
        self.flight.add_tick_callback(self._on_tick)
        self.flight.add_event_callback(self._on_flight_event)
        self.bus.subscribe_status(self._on_status, own=True)
        for name, target in (("bus-writer", self._writer), ("monitor", self._loop)):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        if self.options.replan and self.options.prebuild:
            th = threading.Thread(target=self._prepare, name="replan-prebuild", daemon=True)
            th.start()
            self._threads.append(th)
        else:
            self.prepared.set()
        for vid in self.mission.vehicle_ids:
            self._publish_plan(vid, self.references[vid], self.plan_version, "initial")
        return self

    def close(self) -> None:
        """Stop the threads (running replans are waited for) and close an owned bus."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._fleet.shutdown(wait=True, cancel_futures=True)
        self._out.put(None)
        for th in self._threads:
            if th.name != "replan-prebuild":
                th.join(timeout=5.0)
        if self._owns_bus and self.bus is not None:
            self.bus.close()

    def __enter__(self) -> Monitor:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _prepare(self) -> None:
        """Build every solver a replan or a reassignment needs (``Replanner.prepare`` with the
        attrition solvers for the loss of any one drone), then log the setpoint stream's tick
        gaps while it ran (event ``replan_prepared``)."""
        m0 = time.monotonic()
        try:
            t = self.replanner.prepare(self.mission.vehicle_ids, attrition=True)
            self.prepare_time = t
            self.prepare_window = (m0, time.monotonic())
            log.info("monitor: replanning and reassignment solvers ready in %.2f s", t)
        except Exception:  # noqa: BLE001 - replanning still works, solvers build on demand
            log.exception("monitor: pre-building the replanning solvers failed")
        finally:
            self.prepared.set()
        if self.prepare_time is not None and not self._stop.is_set():
            try:
                self._event("replan_prepared", f"replanning and reassignment solvers ready in "
                            f"{self.prepare_time:.2f} s", prepare_time=self.prepare_time)
            except Exception:  # noqa: BLE001 - a log problem must not stop the monitor
                log.debug("monitor: replan_prepared event", exc_info=True)

    # ---- bus output ----------------------------------------------------------------------------
    def _writer(self) -> None:
        while True:
            job = self._out.get()
            if job is None:
                return
            try:
                job()
            except BusError as exc:
                log.warning("monitor: bus publish failed: %s", exc)
            except Exception:  # noqa: BLE001
                log.exception("monitor: bus writer job failed")

    def _publish_plan(self, vid: str, traj: VehicleTrajectory, version: int, reason: str) -> None:
        msg = TrajectoryMessage.from_trajectory(traj, plan_version=version, reason=reason,
                                                t_mission=self._now_or_none())
        bus = self.bus
        self._out.put(lambda: bus.publish_plan(msg))

    def _now(self) -> float:
        return float(self.flight.mission_time())

    def _now_or_none(self) -> float | None:
        t = self._now()
        return t if math.isfinite(t) else None

    def _event(self, kind: str, text: str, level: str = "info", vehicle: str | None = None,
               **fields: Any) -> None:
        """A flight-log event (and, through the event callback, a bus event)."""
        emit = getattr(self.flight, "event", None) or self.flight._event
        emit(kind, text, level=level, vehicle=vehicle, **fields)

    def _on_flight_event(self, ev: Any) -> None:
        """Forward every flight event to the bus; note losses the flight itself decided."""
        # a vehicle the flight released itself (takeover, failsafe) is in flight.lost: the
        # watch loop marks it lost and reassigns
        if self._stop.is_set():
            return
        if ev.kind == "preflight" and ev.text.startswith("preflight passed"):
            self._apply_vehicle_limits()
        if ev.kind == "interrupt" and self._interrupted_at is None:
            t_int = self._now_or_none()
            self._interrupted_at = t_int if t_int is not None else -math.inf
        kind = _BUS_KIND.get(ev.kind, ev.kind)
        data = dict(ev.fields)
        if ev.kind == "mode":
            data = {"from": ev.fields.get("previous"), "to": ev.fields.get("mode"),
                    "armed": ev.fields.get("armed")}
        vehicles = [ev.vehicle] if ev.vehicle else list(self.mission.vehicle_ids)
        severity = _SEVERITY.get(ev.level, "info")
        t = self._now_or_none()
        bus = self.bus
        for vid in vehicles:
            msg = BusEvent(vid, kind, ev.text, severity, t_mission=t, data=data)
            self._out.put(lambda msg=msg: bus.publish_event(msg))

    # ---- statuses ------------------------------------------------------------------------------
    def _on_tick(self, tick: Any) -> None:
        """Flight hook thread: publish every vehicle's status."""
        self._tick_count += 1
        if self._stop.is_set() or self._tick_count % max(1, self.options.status_every):
            return
        offset = tick.clock - tick.t if math.isfinite(tick.t) else math.nan
        for vid, state in tick.states.items():
            t_sample: float | None = None
            if math.isfinite(offset):
                pt = getattr(state, "position_time", math.nan)
                t_sample = (pt - offset) if math.isfinite(pt) else None
            with self._lock:
                version = self.versions.get(vid, 0)
            try:
                progress = self.progress(vid, t_sample)
            except Exception:  # noqa: BLE001 - a progress bug must never silence the status
                log.exception("monitor: progress of %s", vid)
                progress = None
            status = status_from_state(state, t_mission=t_sample, progress=progress,
                                       plan_version=version)
            try:
                self.bus.publish_status(status)
            except (BusError, ValueError) as exc:
                if not self._warned_publish:
                    self._warned_publish = True
                    log.warning("monitor: cannot publish status: %s", exc)

    def _on_status(self, status: VehicleStatus) -> None:
        """Bus callback: task tracking and the velocity history (for a)."""
        if status.mission and status.mission != self.mission.name:
            return
        t = status.t_mission
        if t is None or status.vehicle not in self._history:
            return
        p = np.asarray(status.position, dtype=float)
        v = np.asarray(status.velocity, dtype=float)
        if not np.all(np.isfinite(p)):
            return
        hist = self._history[status.vehicle]
        if hist and t <= hist[-1][0]:
            return
        hist.append((t, np.where(np.isfinite(v), v, 0.0)))
        if t >= 0.0 and (self._interrupted_at is None or t < self._interrupted_at):
            self.tracker.update(status.vehicle, t, p)
            k = int(round(t / self.ts))
            flown = self._flown[status.vehicle]
            if k < len(flown):
                flown[k] = p
                self._flown_last[status.vehicle] = max(self._flown_last[status.vehicle], k)

    def _task_done(self, vehicle: str, unit: str, t: float) -> None:
        task = self.tracker.units[unit].task
        self._event("task_done", f"{vehicle}: {unit} done at t={t:.2f} s", vehicle=vehicle,
                    task=unit, parent=task, t_done=t)

    def progress(self, vid: str, t: float | None) -> Progress:
        """Tasks done / total of ``vid``'s route, the one under way and the next."""
        with self._lock:
            route = list(self.routes.get(vid, []))
            version = self.versions.get(vid, 0)
            ref = self.references.get(vid)
        done = self.tracker.done()
        n_done = sum(1 for u in route if u in done)
        current = self.tracker.in_progress(vid)
        if current is None and t is not None and ref is not None:
            k = int(round(t / self.ts))
            for s, e, uid in self._route_windows(vid, version, ref, route):
                if s <= k <= e and uid not in done:
                    current = uid
                    break
        nxt = next((u for u in route if u not in done and u != current), None)
        return Progress(n_done, len(route), current, nxt)

    def _route_windows(self, vid: str, version: int, ref: VehicleTrajectory,
                       route: list[str]) -> list[tuple[int, int, str]]:
        key = (vid, version)
        out = self._windows.get(key)
        if out is None:
            out = []
            for uid in route:
                w = service_window(self.tracker.units[uid], ref.p, self.ts)
                if w is not None:
                    out.append((w[0], w[1], uid))
            out.sort()
            self._windows[key] = out
        return out

    def _measured(self, vid: str) -> tuple[DroneState, float] | None:
        """The latest bus state of ``vid`` (a from the bus velocities over ~0.15 s)."""
        c = self.cache.get(vid, self.mission.name)
        if c is None or c.status.t_mission is None:
            return None
        st = c.status
        p = np.asarray(st.position, float)
        v = np.asarray(st.velocity, float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return None
        a = np.zeros(3)
        hist = list(self._history[vid])
        if len(hist) >= 2:
            t1, v1 = hist[-1]
            older = [(t0, v0) for t0, v0 in hist if t1 - t0 >= 0.15]
            if older:
                t0, v0 = older[-1]
                a = (v1 - v0) / (t1 - t0)
        return DroneState(p, v, a, float(st.t_mission)), c.age() * self.speedup

    # ---- the watch loop ------------------------------------------------------------------------
    def _loop(self) -> None:
        period = max(0.005, self.ts / self.speedup)
        end = self.mission.horizon
        while not self._stop.wait(period):
            try:
                now = self._now()
                if not math.isfinite(now) or now < 0.0 or now > end:
                    continue
                self._watch(now)
            except Exception:  # noqa: BLE001 - the loop must survive anything
                log.exception("monitor loop failed")

    def _flying_mission(self, vid: str) -> bool:
        """The executor flies the mission with ``vid`` now (its expectation is offboard)."""
        if getattr(self.flight, "aborting", False):
            return False
        expectation = getattr(self.flight, "expectation", None)
        if expectation is None:
            return True
        exp = expectation(vid)
        return exp.offboard or vid in getattr(self.flight, "lost", {})

    def _expected_mode(self, vid: str) -> str | None:
        expected_mode = getattr(self.flight, "expected_mode", None)
        return expected_mode(vid) if expected_mode is not None else self._offboard.get(vid)

    def _watch(self, now: float) -> None:
        opts = self.options
        for vid in self.mission.vehicle_ids:
            with self._lock:
                if vid in self.lost:
                    continue
            if not self._flying_mission(vid):
                continue  # held, landing or not ours: nothing to watch for the mission
            flight_lost = getattr(self.flight, "lost", {})
            if vid in flight_lost:
                self._lose(vid, str(flight_lost[vid]))
                continue
            c = self.cache.get(vid, self.mission.name)
            if c is None:
                if now > opts.lost_timeout:
                    self._lose(vid, f"no status on the bus for {now:.1f} s")
                continue
            st = c.status
            age = c.age() * self.speedup
            # (a status from just before t = 0 has no mission time: its age says enough)
            sample_age = now - st.t_mission if st.t_mission is not None else 0.0
            hb = st.link.heartbeat_age_s
            if age > opts.lost_timeout:
                self._lose(vid, f"no status on the bus for {age:.1f} s")
                continue
            if self._contradicted(vid, st, now):
                continue
            if sample_age > opts.lost_timeout:
                self._lose(vid, f"no position from the vehicle for {sample_age:.1f} s "
                                f"(link lost or crashed)")
                continue
            # nothing at all from it (any message, the flight's own link), for longer than
            # the loss timeout its heartbeat rate sets: a heartbeat lost on a lossy link
            # (PX4 sends them at 1 Hz) is not a lost vehicle
            silent, limit = self._link_silence(vid, hb)
            if silent is not None and silent > limit:
                self._lose(vid, f"nothing received for {silent:.1f} s (loss timeout "
                                f"{limit:.1f} s)")
                continue
            # the expectation is read after the status: a hold or land the executor commands
            # is expected before the vehicle can report it
            expected = self._expected_mode(vid)
            if not self._flying_mission(vid):
                continue
            if (expected and st.mode and st.mode != expected) or not st.armed:
                self._lose(vid, f"out of offboard control: {st.mode}"
                                f"{'' if st.armed else ' (disarmed)'}")
                continue
            if opts.replan:
                self._check_deviation(vid, st, now)

    def _link_silence(self, vid: str, heartbeat_age: float | None) -> tuple[float | None,
                                                                           float]:
        """(seconds since anything arrived from ``vid`` on the flight's own link, the loss
        timeout: max(``lost_timeout``, 2.5 of its heartbeat intervals, vehicles.link)).
        Without a link (a stand-in flight) the bus status's heartbeat age stands in for it."""
        limit = self.options.lost_timeout
        drv = getattr(self.flight, "drivers", {}).get(vid)
        link = getattr(drv, "link", None)
        health = getattr(link, "health", None)
        if callable(health):
            try:
                h = health()
                return float(h.message_age), max(limit, float(h.loss_timeout))
            except Exception:  # noqa: BLE001 - fall back to the bus status
                log.debug("monitor: no link health of %s", vid, exc_info=True)
        return heartbeat_age, max(limit, 2.5)

    def _contradicted(self, vid: str, st: VehicleStatus, now: float) -> bool:
        """Whether the bus status ``st`` contradicts the flight's own MAVLink telemetry of
        ``vid`` (:func:`executor.bus.bus.status_contradicts`: armed, landed, position within
        max(1 m, η/2) + speed × the sample times' difference); then it is logged and ignored
        (event ``bus_status_rejected``, once until they agree again)."""
        drv = getattr(self.flight, "drivers", {}).get(vid)
        if drv is None:
            return False
        state = drv.state()
        dt = 0.0
        clock = getattr(self.flight, "clock", None)
        if st.t_mission is not None and clock is not None and math.isfinite(now):
            offset = clock.now() - now  # executor clock at mission time 0
            pt = getattr(state, "position_time", math.nan)
            if math.isfinite(pt):
                dt = float(st.t_mission) - (pt - offset)
        reason = status_contradicts(st, state, tolerance_m=max(1.0, 0.5 * self.threshold),
                                    dt_s=dt)
        if reason is None:
            if self._rejected.pop(vid, None) is not None:
                log.info("monitor: %s: bus status agrees with the link again", vid)
            return False
        if vid not in self._rejected:
            self._rejected[vid] = reason
            self._event("bus_status_rejected", f"{vid}: bus status ignored: it contradicts "
                        f"the vehicle's own MAVLink telemetry ({reason})", level="warning",
                        vehicle=vid, reason=reason, station=st.station, session=st.session)
        return True

    def _check_deviation(self, vid: str, st: VehicleStatus, now: float) -> None:
        if st.t_mission is None or st.position is None:
            return  # no position sample in mission time yet (before the clock starts)
        t = float(st.t_mission)
        with self._lock:
            if vid in self._busy or self._fleet_pending or t < self._quiet_until[vid]:
                return
            resume = self._resume.get(vid)
            ref = self.references[vid]
        if t > self.mission.horizon - self.mission.timing.home_hold:
            return
        p = np.asarray(st.position, float)
        target = resume if resume is not None else ref
        dev = float(np.linalg.norm(p - target.sample(t)[0]))
        extra: dict[str, Any] = {}
        if resume is not None:
            reason = f"holding {dev:.2f} m off its plan: retry"
        elif dev > self.threshold:
            reason = f"deviation {dev:.2f} m > η = {self.threshold:.2f} m"
        else:
            risk = self._forecast(vid, t)
            if risk is None:
                return
            reason, extra = risk
        trigger = _Trigger(vid, dev, t, time.perf_counter(), reason, resume is not None, extra)
        with self._lock:
            if vid in self._busy:
                return
            self._busy.add(vid)
        try:
            self._pool.submit(self._single, trigger)
        except RuntimeError:  # shutting down
            with self._lock:
                self._busy.discard(vid)

    def _forecast(self, vid: str, t: float) -> tuple[str, dict[str, Any]] | None:
        """A sub-specification of ``vid`` forecast to fail at its current lag, as (trigger
        text, event fields); None if none (or not time to look again)."""
        opts = self.options
        if not (opts.forecast and math.isfinite(t)) or t < self._next_forecast[vid]:
            return None
        self._next_forecast[vid] = t + opts.forecast_every
        ts = self.ts
        k_now = self._flown_last[vid]
        n_win = int(round(opts.forecast_window / ts))
        if k_now < max(n_win // 2, 4):
            return None
        with self._lock:
            ref = self.references[vid]
            route = list(self.routes.get(vid, []))
        flown = self._flown[vid]
        k0 = max(0, k_now - n_win)
        ks = np.arange(k0, k_now + 1)
        good = np.all(np.isfinite(flown[ks]), axis=1)
        if good.sum() < max(4, n_win // 3):
            return None
        lag, _rms = best_lag(ks[good] * ts, flown[ks][good], ref, max_lag=opts.forecast_max_lag)
        done = self.tracker.done()
        units = [self.tracker.units[u] for u in route if u not in done]
        v = self.mission.vehicle(vid)
        home_steps = int(round(self.mission.timing.home_hold / ts))
        specs = forecast_specs(ref, flown, k_now, lag, units, (v.home.lo, v.home.hi),
                               home_steps, ts, vid)
        risky = [f for f in specs if f.at_risk
                 and t >= self._forecast_quiet.get((vid, f.name), -math.inf)]
        if not risky:
            return None
        for f in risky:
            self._forecast_quiet[(vid, f.name)] = t + opts.forecast_cooldown
        worst = min(risky, key=lambda f: f.predicted)
        text = (f"forecast: {worst.name} ρ {worst.predicted:+.2f} m at lag {lag:.2f} s "
                f"(planned {worst.planned:+.2f} m)")
        if len(risky) > 1:
            text += f", also {', '.join(f.name for f in risky if f is not worst)}"
        return text, {"lag": lag, "predicted": {f.name: f.predicted for f in risky},
                      "planned": {f.name: f.planned for f in risky}}

    def _apply_vehicle_limits(self) -> None:
        """Cap the replanner's relaxed limits at the autopilots' own (read at preflight):
        :meth:`planning.replan.Replanner.set_caps` per vehicle, so a replan never asks for
        more than the vehicle flies (issue 10 §3)."""
        limits = getattr(self.flight, "vehicle_limits", None)
        if not limits or self._limits_applied:
            return
        self._limits_applied = True
        applied = []
        for vid, lim in limits.items():
            caps = replan_caps(lim)
            if caps is None or vid not in self.mission.vehicle_ids:
                continue
            self.replanner.set_caps(vid, caps)
            applied.append(vid)
        if applied:
            log.info("monitor: replanning limits capped at the autopilots' for %s",
                     ", ".join(sorted(applied)))

    # ---- single-drone replans ------------------------------------------------------------------
    def _single(self, trig: _Trigger) -> None:
        vid = trig.vehicle
        result = "failed"
        try:
            result = self._single_inner(trig)
        except Exception:  # noqa: BLE001
            log.exception("replan of %s failed", vid)
            with self._lock:
                self._quiet_until[vid] = self._now() + self.options.hold_retry
        finally:
            with self._lock:
                self._busy.discard(vid)
            log.debug("replan %s: %s", vid, result)

    def _timing(self, kind: str) -> SpliceTiming:
        """``replanner.latency.splice(kind, now, Ts, speedup)`` with the monitor's quantile and
        margin: the splice step and the wall deadline of the replan started now."""
        return self.latency.splice(kind, self._now(), self.ts, self.speedup,
                                   q=self.options.latency_quantile,
                                   margin=self.options.latency_margin)

    def _single_inner(self, trig: _Trigger) -> str:
        vid = trig.vehicle
        timing = self._timing("single")
        wall0 = time.perf_counter()
        k_s = timing.splice_step
        meas = self._measured(vid)
        if meas is None:
            return "no_state"
        with self._lock:
            flown_ref = self.references[vid]
        state = self._predict(meas[0], flown_ref, timing.splice_time)
        with self._lock:
            refs = dict(self.references)
            if trig.resume and vid in self._resume:
                refs[vid] = self._resume[vid]
            versions = dict(self.versions)
            route = list(self.routes[vid])
            others = [v for v in self.mission.vehicle_ids if v != vid and v not in self.lost]
            obstacles = dict(self.lost_positions)
        done = set(self.tracker.done())
        req = ReplanRequest(vid, state, k_s, refs, route, done, others=others,
                            obstacles=obstacles, deadline=timing.deadline)
        res = self.replanner.replan(req)
        in_hand = time.perf_counter()
        self.latency.observe("single", in_hand - wall0, res.hit_deadline)
        trig.fields.update(deadline_slack=timing.deadline - in_hand, lead=timing.lead)
        return self._commit_single(trig, res, versions)

    def _predict(self, st: DroneState, ref: VehicleTrajectory, t_s: float) -> DroneState:
        """The drone's state at the splice time ``t_s``. Until then the flight still streams
        ``ref``, which the autopilot tracks: the tracking error e = p − p* (and ė) decays as a
        critically damped closed loop of natural frequency ω (``predict_omega``; PX4's
        position P 0.95 × velocity P 1.8 give ω ≈ 1.3 rad/s):

            e(t) = (e₀ + (ė₀ + ω e₀) τ) e^(−ωτ),   τ = t − t₀,

        and p(t_s) = p*(t_s) + e, v = v* + ė, a = a* + ë. A straight extrapolation
        p + v τ + a τ²/2 of a drone a gust is pushing would put the replan's start metres
        beyond where the controller brings it back (``predict_omega`` 0: that extrapolation)."""
        omega = self.options.predict_omega
        if omega <= 0 or not math.isfinite(st.t):
            return st.predict(t_s)
        p0, v0, a0, _ = ref.sample(st.t)
        p1, v1, a1, _ = ref.sample(t_s)
        e0 = st.p - p0
        de0 = st.v - v0
        tau = max(0.0, t_s - st.t)
        b = de0 + omega * e0
        decay = math.exp(-omega * tau)
        e = (e0 + b * tau) * decay
        de = (de0 - omega * b * tau) * decay
        dde = (-omega * (b + de0) + omega * omega * b * tau) * decay
        return DroneState(p1 + e, v1 + de, a1 + dde, t_s)

    def _commit_single(self, trig: _Trigger, res: ReplanResult,
                       versions: Mapping[str, int]) -> str:
        vid = trig.vehicle
        ts = self.ts
        with self._lock:
            if vid in self.lost or self._fleet_pending:
                self._record(trig, "superseded", None, res, None, "a reassignment is under way")
                return "superseded"
            changed = [o for o, ver in versions.items()
                       if o != vid and self.versions.get(o) != ver]
            if changed and res.accepted:
                others = {o: self.references[o].p for o in self.mission.vehicle_ids
                          if o != vid and o not in self.lost}
                others.update({o: p[None] for o, p in self.lost_positions.items()})
                k_e = int(round(res.rejoin_time / ts)) if res.rejoin_time else \
                    len(res.trajectory.t) - 1
                ok, _ = self.replanner.check_safety(vid, res.trajectory.p[res.splice_step:k_e + 1],
                                                    res.splice_step, others)
                if not ok:
                    self._quiet_until[vid] = -math.inf
                    self._record(trig, "conflict", None, res, None,
                                 f"{', '.join(changed)} replanned meanwhile")
                    return "conflict"
            if not self._flying_mission(vid):
                self._record(trig, "aborted", None, res, None,
                             "the executor is holding or landing the vehicle")
                return "aborted"
            try:
                self.flight.splice(vid, res.trajectory, res.splice_time)
            except ValueError as exc:
                if not self._flying_mission(vid):
                    self._record(trig, "aborted", None, res, None, str(exc))
                    return "aborted"
                self._quiet_until[vid] = -math.inf
                self._record(trig, "late", None, res, None, str(exc))
                log.info("replan %s too late: %s", vid, exc)
                return "late"
            if res.result == "hold":
                self._resume.setdefault(vid, self.references[vid])
                self._quiet_until[vid] = res.splice_time + self.options.hold_retry
            else:
                self._resume.pop(vid, None)
                self._quiet_until[vid] = res.splice_time + self.options.settle
            self.references[vid] = res.trajectory
            if res.visits is not None:
                self.routes[vid] = route_units(res.visits)
            self.plan_version += 1
            version = self.versions[vid] = self.plan_version
        latency = time.perf_counter() - trig.wall
        self._publish_plan(vid, res.trajectory, version, f"replan: {trig.reason}")
        self._record(trig, res.result, latency, res, version, res.message)
        return res.result

    def _record(self, trig: _Trigger, result: str, latency: float | None,
                res: ReplanResult | None, version: int | None, message: str) -> None:
        lat = latency if latency is not None else time.perf_counter() - trig.wall
        rho = res.robustness if res is not None and math.isfinite(res.robustness) else None
        rec = ReplanRecord(trig.vehicle, trig.reason, trig.deviation, trig.t_mission, result,
                           lat, res.splice_time if res is not None else None, rho, version,
                           message)
        with self._lock:
            self.records.append(rec)
        level = "warning" if result in ("hold", "rest_of_mission", "late", "conflict") else "info"
        fields: dict[str, Any] = {
            "deviation": trig.deviation, "latency": lat, "result": result, "robustness": rho,
            "trigger": trig.reason, "t_trigger": trig.t_mission, "plan_version": version,
            "expected_latency": self.latency.expected("single",
                                                      self.options.latency_quantile),
            **trig.fields,
        }
        if res is not None:
            fields.update(solve_time=res.solve_time, replan_time=res.total_time,
                          splice_time=res.splice_time, rejoin_time=res.rejoin_time,
                          window_tasks=list(res.tasks), attempts=list(res.attempts),
                          safety_min=min(res.safety.values()) if res.safety else None,
                          method=res.method, hit_deadline=res.hit_deadline,
                          recovering=dict(res.recovering),
                          limits=res.limits.model_dump() if res.limits is not None else None)
        text = f"{trig.vehicle}: replan ({trig.reason}): {result}" + (
            f" — {message}" if message else "")
        self._event("replan", text, level=level, vehicle=trig.vehicle, **fields)

    # ---- attrition -----------------------------------------------------------------------------
    def _lose(self, vid: str, reason: str) -> None:
        """Mark ``vid`` lost (once): bus + flight log, stop streaming to it, reassign."""
        with self._lock:
            if vid in self.lost:
                return
            self.lost[vid] = reason
            meas = self._measured(vid)
            if meas is not None:
                self.lost_positions[vid] = meas[0].p
            self._resume.pop(vid, None)
        now = self._now()
        if vid not in getattr(self.flight, "lost", {}):
            # stop streaming to it (it is not landed with the others); event vehicle_lost
            release = getattr(self.flight, "release", None)
            if release is not None:
                release(vid, reason, kind="vehicle_lost")
            else:
                self.flight._release(vid, reason, kind="vehicle_lost")
        else:  # the flight released it already (failsafe, takeover): say it is lost
            self._event("vehicle_lost", f"{vid}: {reason}", level="error", vehicle=vid,
                        reason=reason)
        log.info("monitor: %s lost at t=%.2f s: %s", vid, now, reason)
        if getattr(self.flight, "aborting", False):
            return  # everything is being brought down: nothing to reassign
        if self.options.replan and math.isfinite(now) and now < self.mission.horizon:
            with self._lock:
                self._fleet_pending += 1
            try:
                self._fleet.submit(self._reassign, vid, reason, time.perf_counter(), now)
            except RuntimeError:
                with self._lock:
                    self._fleet_pending -= 1
        else:
            self._report_unserved(vid, "replanning is off" if not self.options.replan
                                  else "the mission is over")

    def _report_unserved(self, vid: str, reason: str) -> None:
        done = self.tracker.done()
        left = [u for u in self.routes.get(vid, []) if u not in done]
        if left:
            self._event("tasks_dropped", f"{vid}: dropped {', '.join(left)}: {reason}",
                        level="warning", vehicle=vid, tasks=left,
                        reasons=dict.fromkeys(left, reason))

    def _reassign(self, vid: str, reason: str, wall0: float, t_lost: float) -> None:
        try:
            self._reassign_inner(vid, reason, wall0, t_lost)
        except Exception:  # noqa: BLE001
            log.exception("reassignment after losing %s failed", vid)
            self._report_unserved(vid, "the reassignment failed")
        finally:
            with self._lock:
                self._fleet_pending -= 1

    def _reassign_inner(self, vid: str, reason: str, wall0: float, t_lost: float) -> None:
        deadline = time.perf_counter() + 2.0
        while time.perf_counter() < deadline:  # let running single-drone replans finish
            with self._lock:
                if not self._busy:
                    break
            time.sleep(0.005)
        trig = _Trigger(vid, math.nan, t_lost, wall0, f"vehicle_lost {vid}: {reason}")
        for _attempt in range(2):
            timing = self._timing("attrition")
            wall0 = time.perf_counter()
            k_s = timing.splice_step
            with self._lock:
                survivors = [v for v in self.mission.vehicle_ids if v not in self.lost]
                refs = {v: self.references[v] for v in survivors}
                lost = dict(self.lost_positions)
                for lv in self.lost:
                    lost.setdefault(lv, np.full(3, np.nan))
            lost = {k: p for k, p in lost.items() if np.all(np.isfinite(p))}
            if not survivors or k_s >= self.mission.timing.steps - self.replanner.n_home:
                self._report_unserved(vid, "no drone or no time left to take over its tasks")
                return
            states = {s: reference_state(refs[s], k_s) for s in survivors}
            done = set(self.tracker.done())
            res = self.replanner.reassign(AttritionRequest(lost, survivors, states, k_s, refs,
                                                           done, deadline=timing.deadline))
            in_hand = time.perf_counter()
            self.latency.observe("attrition", in_hand - wall0, res.hit_deadline)
            trig.fields.update(deadline_slack=timing.deadline - in_hand, lead=timing.lead)
            if not res.accepted:
                self._record_attrition(trig, res, None, "failed")
                self._report_dropped(vid, res, accepted=False)
                return
            if self._commit_attrition(trig, res):
                self._report_dropped(vid, res, accepted=True)
                return
        self._report_unserved(vid, "the reassignment was too slow for the mission clock")

    def _commit_attrition(self, trig: _Trigger, res: AttritionResult) -> bool:
        ts = self.ts
        with self._lock:
            k_splice = res.splice_step
            now = self._now()
            if now > k_splice * ts - 0.5 * ts:
                # late: splice later if the new plans are still next to the old references
                k_late = int(math.ceil(now / ts)) + 2
                gap = max((float(np.linalg.norm(traj.p[k_late] - self.references[s].p[k_late]))
                           for s, traj in res.trajectories.items()
                           if k_late < len(traj.t) and k_late < len(self.references[s].t)),
                          default=math.inf)
                if gap > self.options.late_tolerance:
                    self._record_attrition(trig, res, None, "late")
                    return False
                log.info("reassignment %.2f s late: spliced at t=%.2f s (gap %.3f m)",
                         now - k_splice * ts, k_late * ts, gap)
                k_splice = k_late
            versions: dict[str, int] = {}
            for s, traj in res.trajectories.items():
                if s in self.lost:
                    continue
                try:
                    self.flight.splice(s, traj, k_splice * ts)
                except ValueError as exc:
                    log.info("reassignment splice of %s failed: %s", s, exc)
                    continue
                self.references[s] = traj
                self.routes[s] = list(res.routes.get(s, []))
                self._resume.pop(s, None)
                self._quiet_until[s] = k_splice * ts + self.options.settle
                self.plan_version += 1
                versions[s] = self.versions[s] = self.plan_version
            self.routes[trig.vehicle] = []
        for s, version in versions.items():
            self._publish_plan(s, res.trajectories[s], version, f"replan: {trig.reason}")
        self._record_attrition(trig, res, versions, "reassigned")
        return True

    def _record_attrition(self, trig: _Trigger, res: AttritionResult,
                          versions: Mapping[str, int] | None, result: str) -> None:
        lat = time.perf_counter() - trig.wall
        rho = res.robustness if math.isfinite(res.robustness) else None
        for s in (versions or {None: None}):
            vehicle = s or trig.vehicle
            version = versions.get(s) if versions and s else None
            rec = ReplanRecord(vehicle, trig.reason, None, trig.t_mission, result, lat,
                               res.splice_step * self.ts, rho, version, res.message)
            with self._lock:
                self.records.append(rec)
            self._event(
                "replan", f"{vehicle}: replan ({trig.reason}): {result} — {res.message}",
                level="info" if result == "reassigned" else "warning", vehicle=vehicle,
                deviation=None, latency=lat, result=result, robustness=rho,
                trigger=trig.reason, t_trigger=trig.t_mission, plan_version=version,
                splice_time=res.splice_step * self.ts, milp_time=res.milp_time,
                build_time=res.build_time, solve_time=res.solve_time,
                replan_time=res.total_time, tasks=sorted(res.remaining),
                route=list(res.routes.get(vehicle, [])) if s else None,
                at_risk=res.at_risk, method=res.method, hit_deadline=res.hit_deadline,
                expected_latency=self.latency.expected("attrition",
                                                       self.options.latency_quantile),
                **trig.fields)

    def _report_dropped(self, vid: str, res: AttritionResult, accepted: bool) -> None:
        if accepted:
            dropped = dict(res.dropped)
        else:
            done = self.tracker.done()
            left = [u for u in self.routes.get(vid, []) if u not in done] or list(res.dropped)
            dropped = {u: res.dropped.get(u, res.message) for u in left}
        if dropped:
            self._event("tasks_dropped",
                        f"{vid} lost: dropped " + "; ".join(f"{u} ({r})"
                                                            for u, r in dropped.items()),
                        level="warning", vehicle=vid, tasks=sorted(dropped), reasons=dropped)
        if res.at_risk:
            log.warning("reassignment: not satisfied by the new plan: %s", res.at_risk)


# ---- helpers ------------------------------------------------------------------------------------


def replan_caps(limits: Any) -> AutopilotCaps | None:
    """:class:`planning.replan.AutopilotLimits` from the flight's
    :class:`executor.flight.plan_gate.AutopilotLimits` (a limit the vehicle did not report does not
    cap anything); None when none is known."""
    fields = ("horizontal_speed", "up_speed", "down_speed", "horizontal_accel", "up_accel",
              "down_accel")
    values = {f: getattr(limits, f, None) for f in fields}
    if all(v is None for v in values.values()):
        return None
    return AutopilotCaps(**{f: float(v) if v is not None else UNCAPPED
                            for f, v in values.items()})


UNCAPPED = 1e6  # m/s, m/s²: a bound nothing reaches


def _on_grid(traj: VehicleTrajectory, ts: float, k_end: int) -> VehicleTrajectory:
    """``traj`` sampled on t_k = k·Ts, k = 0..max(k_end, its own end) (held at its end)."""
    k_last = max(k_end, int(math.ceil(traj.t[-1] / ts - 1e-9)))
    t = np.arange(k_last + 1) * ts
    if len(traj.t) == len(t) and np.allclose(traj.t, t, atol=1e-9):
        return traj
    tt = np.clip(t, traj.t[0], traj.t[-1])
    cols = [np.column_stack([np.interp(tt, traj.t, arr[:, j]) for j in range(3)])
            for arr in (traj.p, traj.v, traj.a)]
    past = t > traj.t[-1]
    cols[1][past] = 0.0
    cols[2][past] = 0.0
    yaw = np.interp(tt, traj.t, np.unwrap(traj.yaw))
    return VehicleTrajectory(traj.vehicle_id, t, cols[0], cols[1], cols[2], yaw)


def attach(flight: Any, plan: Plan, bus: Bus,
           options: MonitorOptions | None = None, owns_bus: bool = False) -> Monitor:
    """Start monitoring ``flight`` (call before ``flight.run()``); ``monitor.close()`` after."""
    return Monitor(flight, plan, bus, options, owns_bus=owns_bus).start()


def add_monitor_arguments(parser: argparse.ArgumentParser) -> None:
    """``--bus ENDPOINT``, ``--no-replan``, ``--lost-timeout S``, ``--bus-credentials DIR``,
    ``--bus-name NAME`` (defined in the light :mod:`executor.cli.commands.fly`)."""
    from executor.cli.commands.fly import add_monitor_arguments as add

    add(parser)


def options_from_args(args: argparse.Namespace) -> MonitorOptions:
    """:class:`MonitorOptions` from the flags; :class:`MonitorArgumentError` on bad values."""
    timeout = float(getattr(args, "lost_timeout", MonitorOptions.lost_timeout))
    if not (math.isfinite(timeout) and timeout > 0):
        raise MonitorArgumentError(f"--lost-timeout: must be a positive number of seconds, "
                                   f"not {timeout:g}")
    return MonitorOptions(replan=not getattr(args, "no_replan", False), lost_timeout=timeout)


def open_bus(mission_name: str, endpoint: str | None, security: Any = None,
             session_id: str | None = None) -> Bus:
    """``--bus ENDPOINT``: a client of that router; none: the default loopback peer setup.
    ``security`` (:class:`executor.bus.auth.BusSecurity`): the authenticated bus;
    ``session_id``: the flight's id (stamped on every message)."""
    if endpoint:
        try:
            validate_endpoint(endpoint)
        except ValueError as exc:
            raise MonitorArgumentError(f"--bus: {exc}") from None
        try:
            return Bus.open(mission_name, connect=[endpoint], mode="client",
                            security=security, session_id=session_id)
        except (BusError, ValueError) as exc:
            raise MonitorArgumentError(f"--bus {endpoint}: {exc}") from None
    try:
        return Bus.open(mission_name, security=security, session_id=session_id)
    except (BusError, ValueError) as exc:
        raise MonitorArgumentError(f"--bus: {exc}") from None


def attach_from_args(flight: Any, plan: Plan, args: argparse.Namespace) -> Monitor:
    """Open the bus as the flags say (``--bus``, ``--bus-credentials``: an
    :class:`executor.cli.options.InputError` for bad credentials) with the flight's id as its
    session id, record station and session in the flight log, and attach a monitor that owns
    (and closes) the bus."""
    from executor.bus.auth import bus_security_from_args

    options = options_from_args(args)
    security = bus_security_from_args(args)
    session_id = getattr(flight, "flight_id", None)
    bus = open_bus(plan.mission.name, getattr(args, "bus", None), security, session_id)
    emit = getattr(flight, "event", None)
    if emit is not None:
        emit("bus", f"status bus: station {bus.station}, session {bus.session_id}"
             + (f", TLS as {security.name!r}" if security is not None else
                " (unauthenticated loopback)" if not getattr(args, "bus", None) else ""),
             station=bus.station, session_id=bus.session_id, secure=security is not None)
    return attach(flight, plan, bus, options, owns_bus=True)
