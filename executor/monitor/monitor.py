"""The mission monitor: vehicle status on the bus, event-triggered replanning, attrition.

Wiring (``executor fly`` / ``executor dry-run``)::

    add_monitor_arguments(parser)   # executor.cli.commands.fly: --bus, --no-replan, ...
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
* **Only its own statuses, checked against MAVLink**: the monitor reads the statuses
  its own bus published (``own=True``: the bus's HMAC tag, which no other process can forge or
  replay), and before acting on one cross-checks it against the flight's own MAVLink state of
  that vehicle (:func:`executor.bus.bus.status_contradicts`); a status that contradicts the link is
  logged (event ``bus_status_rejected``, once per vehicle until they agree again) and ignored.
* **Trigger** (paper §4.3): ‖p̃_d(t_k) − p*_d(t_k)‖ > η (``mission.safety.replan_threshold``),
  p̃ the bus position at its sample time t_k, p* the drone's current reference. A replan of d
  runs on a monitor thread (never on the tick thread, never two for one drone), in the order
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
* **Settle check**: a drone rejoined to its plan that is still more than ``settle_fraction``
  η off it ``settle_check`` s after the rejoin time is replanned once more from where it is
  (trigger text ``not settled: …``). The splice-time prediction assumes the autopilot's loop
  brings a pushed drone back as a damped second-order system; after a gust its velocity
  integrator is wound up, so it overshoots the correction and flies the plan ~0.6 m off for
  seconds, within η, unless replanned from its actual state.
* **Forecast trigger**: besides ‖p̃ − p*‖ > η, every ``forecast_every`` s the
  drone's best-fit lag behind its reference is measured and its remaining sub-specifications
  (tasks of its route not done yet, its home hold) are evaluated on the flown samples followed
  by the reference delayed by that lag (:mod:`executor.monitor.prediction`); one predicted to fall
  to
  ρ <= 0 while the reference satisfies it triggers a single-drone replan now (trigger text
  ``forecast: …``, event fields ``predicted`` and ``lag``), at most once per sub-specification
  per ``forecast_cooldown`` s. Such a replan that finds nothing better than a hold keeps the
  plan (result ``kept``, no plan version; ``method`` still says what the replanner found): the
  drone is within η of it, and a hold would give up its tasks and its home hold.
* **Splice time** t_s = now + K·(min(L, cap) + margin) + 2 Ts with L a high quantile
  (``latency_quantile``) of the measured replan latencies of that kind (the replanner's one
  :class:`planning.replan.LatencyModel`, ``replanner.latency``), not the median; the replanner
  is given the deadline 1.5 Ts before t_s and keeps it, so a splice is never late.
* **Before the mission clock** (``prebuild``, :mod:`executor.monitor.preparation`): at attach
  the replanner's worker process (:mod:`planning.replan.worker`) starts building every
  vehicle's replanning solvers and every single loss's reassignment solver (the NLP graphs
  from the on-disk cache, :mod:`planning.optimizer.disk_cache`); the flight's start condition
  ``replanner`` holds the fleet at its first samples until they are ready (event
  ``replan_prepared`` per vehicle). Solves, reassignments and builds run in that process: the
  streamer, the deviation check and the minimum-jerk correction here never wait on them; a
  result not back by its deadline is done without (the checked minimum-jerk / hold).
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
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from executor.bus.bus import Bus, BusError, validate_endpoint
from executor.monitor.dispatch import _SingleReplans
from executor.monitor.options import (
    UNCAPPED,
    MonitorArgumentError,
    MonitorOptions,
    ReplanRecord,
    TaskTracker,
    _on_grid,
    options_from_args,
    replan_caps,
)
from executor.monitor.preparation import _Preparation
from executor.monitor.publishing import _Publishing
from executor.monitor.reassign import _Reassignment
from executor.monitor.triggers import _Triggers
from planning.mission import Mission
from planning.replan import (
    LatencyModel,
    Replanner,
    route_units,
)
from planning.task_service import ServiceTracker
from planning.trajectory import Plan, VehicleTrajectory

log = logging.getLogger(__name__)

__all__ = ["Monitor", "MonitorArgumentError", "MonitorOptions", "ReplanRecord", "TaskTracker",
           "UNCAPPED", "attach", "attach_from_args", "open_bus", "options_from_args", "replan_caps"]


# ---- the monitor --------------------------------------------------------------------------------


class Monitor(_Publishing, _Triggers, _SingleReplans, _Reassignment, _Preparation):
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
        # vehicle -> mission time its last rejoin is checked for having settled (triggers)
        self._settle_at: dict[str, float] = {}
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
        self._drag_frozen: dict[str, float] = {}  # vehicle -> k when its estimate was frozen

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
        self._start_preparation()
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
        self.replanner.close()  # the worker process is ended and joined
        for th in self._threads:
            # the preparation threads stop at their next step (``_stop``); a step in native
            # code is waited for, never left to be unwound at interpreter exit
            th.join(timeout=60.0 if th.name in ("replan-prebuild", "replan-warm-here") else 5.0)
        if self._owns_bus and self.bus is not None:
            self.bus.close()

    def __enter__(self) -> Monitor:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def attach(flight: Any, plan: Plan, bus: Bus,
           options: MonitorOptions | None = None, owns_bus: bool = False) -> Monitor:
    """Start monitoring ``flight`` (call before ``flight.run()``); ``monitor.close()`` after."""
    return Monitor(flight, plan, bus, options, owns_bus=owns_bus).start()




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
