"""The flight loop: connect, preflight, take every drone to its first sample, fly the plan on one
mission clock, hold at home, land, disarm.

:class:`Flight` sequences the phases; each phase is a collaborator in a module of its own:

================================  ===========================================================
:mod:`executor.flight.clock`      executor time (vehicle seconds, scaled by the speedup)
:mod:`executor.flight.streamer`   the setpoint streamer (absolute deadlines w₀ + j·Ts/K) and
                                  its segments
:mod:`executor.flight.connect`    links opened, heartbeat, telemetry rates, local origin
:mod:`executor.flight.preflight`  six checks per vehicle, the plan gate
:mod:`executor.flight.failsafes`  the geofence, the GCS-loss failsafe, and their restoration
:mod:`executor.flight.takeoff`    offboard entry, arming, takeoff, transit to the first samples
:mod:`executor.flight.mission`    the mission clock, splices
:mod:`executor.flight.bringdown`  the home hold and every end of a flight
:mod:`executor.flight.land`       hold, land, confirmed disarmed on the ground
:mod:`executor.flight.separated`  holds and landings that keep Γ_dis (geometry:
                                  :mod:`executor.flight.landing`)
:mod:`executor.flight.recovery`   vehicles their autopilot stopped, landed once it is over
:mod:`executor.flight.interrupts` SIGINT/SIGTERM levels
:mod:`executor.flight.watch`      telemetry, mode changes, takeovers and failsafes
:mod:`executor.flight.events`     events and ticks, dispatched on threads of their own
================================  ===========================================================

Hooks for the monitor (replanning)
----------------------------------
* :meth:`Flight.add_tick_callback` — ``cb(tick: Tick)`` after every tick, on a hook thread (a
  slow callback never delays the stream; it sees the latest tick, ``Tick.dropped`` counts the
  ones it missed), with every vehicle's state and the setpoint just sent.
* :meth:`Flight.add_event_callback` — ``cb(event: FlightEvent)`` for mode/arming changes,
  ``offboard_lost`` (pilot takeover, failsafe), link loss, phases.
* :meth:`Flight.splice` — replace a vehicle's trajectory from a future mission time.
* :meth:`Flight.release` — give a vehicle up (the others fly on); :meth:`Flight.event` — record
  an event in the log and tell the operator; :meth:`Flight.mission_time`.
* :meth:`Flight.expectation` / :meth:`Flight.expected_mode` — what the executor expects of a
  vehicle now (:mod:`executor.flight.control`: offboard, hold, land, ...), the one source of truth
  the monitor and the flight's own mode watch both read; :attr:`Flight.aborting`.

Gates (:mod:`executor.flight.gates`): the transit ends when every drone's position *averaged over a
window* is at its first sample and its heading at the first sample's yaw; the final LAND waits
until every drone has settled in its home box; the preflight accepts a drone on the ground up to
its mission ``home_tolerance`` outside its home box (estimate drift).

Interrupts (SIGINT/SIGTERM, or :meth:`Flight.interrupt`), in every phase
-----------------------------------------------------------------------
1st: every vehicle the executor armed that is in the air holds (PX4 AUTO.LOITER, ArduPilot
BRAKE) for ``interrupt_hold``, then lands; one still on the ground is disarmed; then each is
confirmed disarmed on the ground from its own telemetry (HEARTBEAT armed flag, EXTENDED_SYS_STATE
landed state), with its height reported every ``progress_period`` (events ``landing_progress``,
``touchdown``, ``disarmed``). During the final landing it simply goes on landing. 2nd: land at
once, no hold. 3rd: stop waiting and return, naming the vehicles still airborne (event
``exit``): their own modes (LAND goes on) and failsafes act. A vehicle refusing LAND is retried
``land_attempts`` times, then reported by name. The executor's own hold or land is never "lost
offboard control" (:mod:`executor.flight.control`).
"""

from __future__ import annotations

import gc
import logging
import math
import secrets
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from executor.flight import connect as _connect
from executor.flight.bringdown import BringDown
from executor.flight.clock import Clock
from executor.flight.connect import signing_configs
from executor.flight.control import ControlTable, Expectation
from executor.flight.events import (
    EventBus,
    FlightAborted,
    FlightEvent,
    Interrupted,
    Tick,
    TickHooks,
)
from executor.flight.failsafes import Safeguards
from executor.flight.interrupts import Interrupts
from executor.flight.land import Lander
from executor.flight.mission import MissionPhase
from executor.flight.options import FlightOptions, FlightResult
from executor.flight.pace import VehicleClockPace
from executor.flight.preflight import Preflight
from executor.flight.recovery import Recovery
from executor.flight.separated import SeparatedLanding
from executor.flight.streamer import (
    ROW,
    Segment,
    Streamer,
    line_rows,
    sample_rows,
    to_ned,
    yaw_rates,
)
from executor.flight.takeoff import Takeoff
from executor.flight.waits import height
from executor.flight.watch import VehicleWatch
from executor.log.flightlog import FlightLogWriter
from planning.mission import Mission
from planning.trajectory import Plan, VehicleTrajectory
from vehicles.autopilots import CommandError
from vehicles.drag import DragEstimator
from vehicles.driver import VehicleDriver
from vehicles.gcs import GcsForwarder
from vehicles.link import LinkError, LinkHub
from vehicles.signing import SigningConfig
from vehicles.state import VehicleState
from vehicles.velocity_bias import VelocityBiasEstimator

__all__ = [
    "ROW", "Clock", "Flight", "FlightAborted", "FlightEvent", "FlightOptions", "FlightResult",
    "Interrupted", "Segment", "Streamer", "Tick", "line_rows", "sample_rows", "signing_configs",
    "yaw_rates",
]

log = logging.getLogger(__name__)


class Flight:
    """Flies ``plan``: ``Flight(plan, urls).run()``; ``urls`` override the mission's URLs."""

    def __init__(self, plan: Plan, *, urls: dict[str, str] | None = None,
                 options: FlightOptions | None = None, log_path: str | Path | None = None,
                 notify: Callable[[FlightEvent], None] | None = None,
                 signing: Mapping[str, SigningConfig | None] | None = None,
                 gcs_urls: Sequence[str] = (), gcs_control: bool = False) -> None:
        """``signing``: each vehicle's link key (None: its mission ``signing_key`` if any, see
        :func:`signing_configs`); ``gcs_urls``: forward every vehicle's MAVLink stream to these
        ground control stations (:class:`vehicles.gcs.GcsForwarder`), read-only unless
        ``gcs_control`` (then a GCS's mode change or flight command is a pilot takeover)."""
        self.plan = plan
        self.mission: Mission = plan.mission
        #: this flight's id (16 hex characters): the bus session id, in the log's meta
        self.flight_id = secrets.token_hex(8)
        self.options = o = options or FlightOptions()
        #: the vehicles' own clocks pace the mission clock (:mod:`executor.flight.pace`)
        #: unless a lockstep file does or the options say not to
        self.pace = VehicleClockPace(o.speedup) if o.follow_vehicle_clock and not o.lockstep \
            else None
        self.clock = Clock.in_lockstep(o.speedup, o.lockstep) if o.lockstep else \
            Clock(o.speedup, pace=self.pace)
        self.ts = self.mission.ts
        urls = urls or {}
        unknown = sorted(set(urls) - set(self.mission.vehicle_ids))
        if unknown:
            raise KeyError(unknown[0])
        missing = [vid for vid in self.mission.vehicle_ids if vid not in plan.trajectories]
        if missing:
            raise FlightAborted(f"plan has no trajectory for vehicle {missing[0]!r}")
        self.log: FlightLogWriter | None = (
            FlightLogWriter(log_path, realtime_priority=1 if o.realtime else None)
            if log_path else None)
        if self.log is not None:
            self.log.mission_time = self.clock.now
            # a write error (ENOSPC...) becomes one error event; the flight goes on
            self.log.on_error = lambda text: self._event("log_error", text, level="error")
        # the shared state the phases read and write
        self.phase = "init"
        self.drivers: dict[str, VehicleDriver] = {}
        self.control = ControlTable(self.mission.vehicle_ids)
        self.controlled: set[str] = set()  # we armed it / it is in our offboard mode
        self.lost: dict[str, str] = {}
        self.streamer: Streamer | None = None
        self.vehicle_limits: dict[str, Any] = {}  # autopilot limits read at preflight
        self.ground_z: dict[str, float] = {}
        self.closed = False
        self._aborting = False
        # the collaborators
        self.bus = EventBus(self, notify)
        self.hooks = TickHooks(self)
        self.interrupts = Interrupts(self)
        self.watch = VehicleWatch(self)
        self.safeguards = Safeguards(self)
        self.preflight_phase = Preflight(self)
        self.takeoff = Takeoff(self)
        self.mission_phase = MissionPhase(self)
        self.lander = Lander(self)
        self.separated = SeparatedLanding(self)
        self.recovery = Recovery(self)
        self.bringdown = BringDown(self)
        if signing is None:
            signing = signing_configs(self.mission)
        self.signing: dict[str, SigningConfig | None] = {
            vid: signing.get(vid) for vid in self.mission.vehicle_ids}
        # one receiver thread for every link
        self.hub = LinkHub(self.clock, realtime_priority=9 if o.realtime else None)
        w = self.watch
        for v in self.mission.vehicles:
            self.drivers[v.id] = VehicleDriver(
                v.id, urls.get(v.id, v.url), v.autopilot, self.mission.world.origin,
                sysid=v.sysid, clock=self.clock, on_message=w.on_message,
                on_command=w.on_command, on_change=w.on_change, hub=self.hub,
                signing=self.signing[v.id], on_link_event=w.on_link_event)
        self.drag: dict[str, DragEstimator] = {}
        if o.drag_feedforward:
            for v in self.mission.vehicles:
                self.drag[v.id] = DragEstimator(
                    getattr(v, "drag_feedforward", None), gain=o.drag_gain,
                    max_rate=o.drag_max_rate, window=o.drag_window, adapt=o.drag_adapt)
        self.velocity_bias: dict[str, VelocityBiasEstimator] = (
            {v.id: VelocityBiasEstimator() for v in self.mission.vehicles}
            if o.velocity_bias_feedforward else {})
        self.gcs: GcsForwarder | None = None
        if gcs_urls:
            self.gcs = GcsForwarder(list(gcs_urls), control=gcs_control, hub=self.hub,
                                    clock=self.clock, on_event=w.on_gcs_event,
                                    dialect="ardupilotmega")
        self.gcs_open = False

    # ---- public hooks --------------------------------------------------------------------
    def add_tick_callback(self, cb: Callable[[Tick], None]) -> None:
        """``cb(tick)`` after each streamer tick, on the hook thread (see :class:`Tick`)."""
        self.hooks.callbacks.append(cb)

    def add_event_callback(self, cb: Callable[[FlightEvent], None]) -> None:
        self.bus.callbacks.append(cb)

    def add_start_condition(self, name: str, check: Callable[[], tuple[bool, str]]) -> None:
        """The mission clock does not start until ``check()`` returns ``(True, detail)``; the
        fleet holds at its first samples meanwhile, showing ``waiting for <name>: <detail>``
        (:mod:`executor.flight.mission`). ``check`` runs on the flight's main thread, often:
        keep it cheap."""
        self.mission_phase.add_start_condition(name, check)

    def mission_time(self) -> float:
        """Mission time now (nan before the mission clock starts)."""
        s = self.streamer
        if s is None or s.mission_start is None:
            return math.nan
        return self.clock.now() - s.clock_of(s.mission_start)

    def expectation(self, vehicle_id: str) -> Expectation:
        """What the executor expects of ``vehicle_id`` now (:mod:`executor.flight.control`)."""
        return self.control.get(vehicle_id)

    def expected_mode(self, vehicle_id: str) -> str | None:
        """The flight mode the executor expects ``vehicle_id`` in now: its offboard mode
        during the flight, its hold or land mode once the executor commanded them, None when
        the executor does not command it (not yet, released, disarmed)."""
        return self.control.get(vehicle_id).mode

    @property
    def expect_offboard(self) -> set[str]:
        """The vehicles expected in their offboard mode (read-only view of :attr:`control`)."""
        return set(self.control.with_intent("offboard"))

    @property
    def aborting(self) -> bool:
        """True once the executor brings the vehicles down (interrupt, abort or the final
        landing): no replanning, no attrition, no splices. An interrupt counts from the moment
        it is taken, before the main thread gets to the bring-down (the streamer has braked
        the vehicles already: :meth:`Streamer._stop_moving`)."""
        return self._aborting or self.interrupts.level >= 1

    def set_aborting(self) -> None:
        """From now on no splice; one under way finishes first."""
        self._aborting = True
        with self.mission_phase.lock:
            pass

    @property
    def interrupt_level(self) -> int:
        return self.interrupts.level

    @property
    def events(self) -> list[FlightEvent]:
        return self.bus.events

    @property
    def mission_segments(self) -> dict[str, Segment]:
        return self.mission_phase.segments

    @property
    def mission_end_k(self) -> int:
        return self.mission_phase.end_k

    @property
    def fence_reports(self) -> dict[str, Any]:
        return self.safeguards.fence_reports

    @property
    def gcs_failsafe(self) -> dict[str, dict[str, float]]:
        return self.safeguards.gcs_failsafe

    def open_links(self) -> None:
        """Open every vehicle's port now; raises :class:`LinkError` (one line naming the
        vehicle and URL) for a port in use, an unresolvable host, a missing serial driver."""
        _connect.open_links(self)

    def splice(self, vehicle_id: str, trajectory: VehicleTrajectory, from_time: float) -> int:
        """Fly ``trajectory`` from mission time ``from_time`` on
        (:meth:`executor.flight.mission.MissionPhase.splice`); the first mission tick k."""
        return self.mission_phase.splice(vehicle_id, trajectory, from_time)

    def interrupt(self, level: int | None = None) -> None:
        """As SIGINT: the 1st holds then lands everything, the 2nd lands at once, the 3rd
        stops waiting for the landing (see the module docstring). Safe in a signal handler."""
        self.interrupts.interrupt(level)

    def event(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
              **fields: Any) -> FlightEvent:
        """Record an event (flight log, operator, event callbacks), e.g. from the monitor."""
        return self.bus.emit(kind, text, level=level, vehicle=vehicle, **fields)

    def release(self, vehicle_id: str, why: str, kind: str = "vehicle_lost") -> None:
        """Stop streaming to ``vehicle_id`` and leave it alone (it is not landed at the end);
        the others continue. The flight does this itself on a takeover or failsafe. Refused
        while the executor holds or lands that vehicle (it goes on bringing it down)."""
        exp = self.control.get(vehicle_id)
        if self._aborting and exp.intent in ("hold", "land", "disarm"):
            self._event("release_refused", f"{vehicle_id}: not released ({why}): the executor "
                                           f"is bringing it down ({exp.intent})",
                        level="warning", vehicle=vehicle_id, reason=why)
            return
        self.watch.release(vehicle_id, why, kind)

    def drag_estimates(self) -> dict[str, Any]:
        """Each vehicle's drag feed-forward now (:class:`vehicles.drag.DragEstimate`: k 1/s,
        residual lag s, samples)."""
        return {vid: est.estimate() for vid, est in self.drag.items()}

    def height(self, vid: str, state: VehicleState | None = None) -> float:
        """Height (m) of ``vid`` above the ground it stood on at preflight (or its local
        origin); nan without a position. For the live views (landing progress)."""
        return height(self, vid, state)

    # ---- shared by the phases --------------------------------------------------------------
    def _event(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
               **fields: Any) -> FlightEvent:
        return self.bus.emit(kind, text, level=level, vehicle=vehicle, **fields)

    def _release(self, vid: str, why: str, kind: str) -> None:
        self.watch.release(vid, why, kind)

    def _height(self, vid: str, s: VehicleState | None = None) -> float:
        return height(self, vid, s)

    def expect(self, vid: str, intent: str, reason: str = "") -> None:
        """Write what the executor expects of ``vid`` before commanding it."""
        ap = self.drivers[vid].autopilot
        mode = {"offboard": ap.offboard_mode, "hold": ap.hold_mode,
                "land": ap.land_mode}.get(intent)
        self.control.set(vid, intent, mode, self.clock.now(), reason)

    def segment(self, vid: str, start: int, enu: np.ndarray, phase: str) -> Segment:
        """A streamer segment of ENU rows from tick ``start``, in ``vid``'s local NED."""
        frame = self.drivers[vid].frame
        assert frame is not None
        return Segment(start, enu, to_ned(frame, enu), phase)

    # ---- the phases ------------------------------------------------------------------------
    def connect(self) -> None:
        _connect.connect(self)

    def preflight(self) -> list[str]:
        """Everything that stops a takeoff, in words (empty: go)."""
        return self.preflight_phase.run()

    def start_streamer(self) -> None:
        self.streamer = Streamer(self, self.ts)
        self.streamer.tick_listeners.append(self.hooks.on_stream_tick)
        self.hooks.start()
        self.streamer.start()

    def take_control(self) -> None:
        self.takeoff.take_control()

    def takeoff_and_transit(self) -> None:
        self.takeoff.takeoff_and_transit()

    def fly_mission(self) -> None:
        self.mission_phase.fly()

    def finish(self) -> None:
        self.bringdown.finish()

    def restore_gcs_failsafes(self) -> None:
        self.safeguards.restore()

    # ---- the whole flight -------------------------------------------------------------------
    def run(self) -> FlightResult:
        """Connect, preflight, fly, land; never raises for a flight problem (see result)."""
        old_handlers = self.interrupts.install()
        old_switch = sys.getswitchinterval()
        old_gc = gc.get_threshold()
        result = FlightResult(ok=False, stage="connect",
                              log_path=self.log.path if self.log else None)
        try:
            self._fly(result)
        except Interrupted:
            self.bringdown.safe("operator interrupt")
        except (FlightAborted, LinkError, CommandError) as exc:
            result.problems.append(str(exc))
            self._event("abort", f"flight aborted: {exc}", level="error")
            self.bringdown.safe(str(exc))
        except Exception as exc:  # noqa: BLE001 - a bug must still land everything
            log.exception("flight failed")
            result.problems.append(f"internal error: {type(exc).__name__}: {exc}")
            self._event("abort", f"flight aborted by an internal error: {exc}", level="error")
            self.bringdown.safe("internal error")
        finally:
            if self.safeguards.pending():  # a preflight-only run, an abort before arming
                try:
                    self.safeguards.restore()
                except Exception:  # noqa: BLE001 - closing must go on
                    log.exception("restoring the GCS-loss failsafes failed")
            result.lost = sorted(self.lost)
            result.interrupted = self.interrupt_level
            result.airborne = list(self.bringdown.airborne_at_end)
            result.mission_started = self.streamer is not None and \
                self.streamer.mission_start is not None
            self.close()
            sys.setswitchinterval(old_switch)
            gc.set_threshold(*old_gc)
            gc.unfreeze()
            self.interrupts.restore(old_handlers)
        return result

    def _fly(self, result: FlightResult) -> None:
        """The phases in order, ``result`` updated as they pass; raises what ends them."""
        if self.log is not None:
            self.log.meta(mission=self.mission.name, vehicles=self.mission.vehicle_ids,
                          flight_id=self.flight_id, ts=self.ts, speedup=self.clock.speedup,
                          start_time_ns=time.time_ns(),
                          autopilots={v.id: v.autopilot for v in self.mission.vehicles},
                          urls={vid: d.link.url for vid, d in self.drivers.items()})
            self.log.plan(self.plan)
        self.watch.start_link_stats()
        try:
            self.open_links()
        except LinkError:
            result.bad_input = True
            raise
        self.connect()
        result.stage = "preflight"
        problems = self.preflight()
        if problems:
            result.problems = problems
            if self.preflight_phase.gate_refused:
                result.stage = "plan gate"
                result.bad_input = True
            return
        if self.options.preflight_only:
            result.ok = True
            self._event("dry_run", "preflight only: stopping before arming")
            return
        sys.setswitchinterval(self.options.switch_interval)
        # the cyclic GC stops every thread: move what exists now out of its way and make
        # the young-generation collections rarer (telemetry makes few cycles)
        gc.freeze()
        gc.set_threshold(20000, 50, 50)
        self.start_streamer()
        self.recovery.start()
        self.interrupts.check()
        result.stage = "arming"
        self.take_control()
        result.stage = "takeoff"
        self.takeoff_and_transit()
        result.stage = "mission"
        result.mission_started = True
        self.fly_mission()
        result.stage = "landing"
        self.finish()
        result.ok = not self.lost and self.interrupt_level == 0 \
            and not self.bringdown.airborne_at_end
        result.stage = "done"

    def close(self) -> None:
        """Stop and join every thread of the flight (streamer, hooks, events, link
        statistics, the receiver), close the links and the log."""
        if self.closed:
            return
        self.closed = True
        if self.streamer is not None:
            self.streamer.stop()
        self.watch.stop()
        self.recovery.stop()
        self.separated.stop()
        self.hooks.close()
        self.bus.close()
        if self.gcs is not None and self.gcs_open:
            try:
                self.gcs.close()
            except OSError:
                log.debug("closing the GCS forwarder", exc_info=True)
        for drv in self.drivers.values():
            drv.close()
        self.hub.close()
        if self.log is not None:
            if self.streamer is not None:
                self.log.write_json("/flight/stats", "stlfleet.StreamStats",
                                    {"ticks": self.streamer.j + 1, "late": self.streamer.late,
                                     "skipped": self.streamer.skipped,
                                     "lockstep_held": self.clock.slip})
            self.log.close()
        if self.pace is not None:
            log.info("the clock was held %.2f s (wall) by the vehicles' own clocks",
                     self.clock.slip)
        elif self.clock.lockstep is not None:
            log.info("lockstep: the clock was held %.2f s (wall) by the simulated vehicles",
                     self.clock.slip)
        self.clock.close()
