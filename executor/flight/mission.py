"""The mission: every trajectory started on one mission clock (t_k = k·Ts for all drones,
paper §3.1), flown to its last sample; a vehicle's trajectory replaced from a future sample
on (:meth:`MissionPhase.splice`, the monitor's replans).

Start conditions (:meth:`MissionPhase.add_start_condition`): the mission clock starts only
once every registered ``check()`` returns ``(True, detail)`` — e.g. the replanner's solvers
ready. Takeoff and transit do not wait for them; at the first samples the fleet holds there
(the transit's last row, the first sample, goes on being streamed) with ``waiting for <name>:
<detail>`` on screen (events ``start_wait`` once per condition, ``start_progress`` when the
detail changes), ``start_condition_met`` (name, seconds waited) for each; after
``start_wait_timeout`` the flight is aborted and everyone lands (exit 1).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from executor.flight.events import FlightAborted
from executor.flight.streamer import Segment, sample_rows, to_ned
from executor.flight.waits import wait
from planning.trajectory import VehicleTrajectory

if TYPE_CHECKING:
    from executor.flight.flight import Flight

log = logging.getLogger("executor.flight.flight")

StartCheck = Callable[[], tuple[bool, str]]
#: s: a splice whose time has just passed (a replan back a few ticks after its deadline: the
#: replanner starved of CPU) is flown from the next tick instead of being thrown away
SPLICE_SLIP = 0.15

class MissionPhase:
    """The mission segments of one flight and the mission clock's start."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.segments: dict[str, Segment] = {}
        self.end_k = 0
        self.lock = threading.Lock()  # a splice is never half-done when the flight aborts
        self.start_conditions: dict[str, StartCheck] = {}

    def add_start_condition(self, name: str, check: StartCheck) -> None:
        """The mission clock waits for ``check()`` to return ``(True, detail)``."""
        if not name:
            raise ValueError("a start condition needs a name")
        self.start_conditions[name] = check

    def _ask(self, name: str, check: StartCheck) -> tuple[bool, str]:
        try:
            ok, detail = check()
        except Exception as exc:  # noqa: BLE001 - a broken check is "not ready", said
            log.exception("start condition %s failed", name)
            return False, f"its check failed: {type(exc).__name__}: {exc}"
        return bool(ok), str(detail)

    def wait_for_start(self) -> None:
        """Hold at the first samples until every start condition is met (module docstring);
        FlightAborted after ``start_wait_timeout``, Interrupted on an interrupt."""
        f = self.f
        pending = dict(self.start_conditions)
        if not pending:
            return
        t0 = f.clock.now()
        timeout = f.options.start_wait_timeout
        waiting: set[str] = set()
        shown: dict[str, tuple[str, float]] = {}
        while pending:
            f.interrupts.check()
            now = f.clock.now()
            for name, check in list(pending.items()):
                ok, detail = self._ask(name, check)
                if ok:
                    del pending[name]
                    f._event("start_condition_met",
                             f"{name}: {detail} (waited {now - t0:.1f} s)" if name in waiting
                             else f"{name}: {detail}", name=name, waited=now - t0,
                             detail=detail)
                    continue
                if name not in waiting:
                    waiting.add(name)
                    f.phase = "start wait"
                    shown[name] = (detail, now)
                    f._event("start_wait", f"waiting for {name}: {detail}", level="warning",
                             name=name, detail=detail)
                elif detail != shown[name][0] and now - shown[name][1] >= \
                        f.options.progress_period:
                    shown[name] = (detail, now)
                    f._event("start_progress", f"waiting for {name}: {detail}", name=name,
                             detail=detail, waited=now - t0)
                if now - t0 > timeout:
                    raise FlightAborted(f"the mission clock did not start: {name} not ready "
                                        f"after {timeout:.0f} s ({detail})")
            if not pending:
                break
            if not f.controlled or all(v in f.lost for v in f.controlled):
                raise FlightAborted("no vehicle left under control")
            time.sleep(0.02)

    def fly(self) -> None:
        """Start all trajectories on one mission clock; wait until the last sample is sent."""
        f = self.f
        self.wait_for_start()
        f.phase = "mission"
        s = f.streamer
        assert s is not None
        horizon_k = 0
        for vid, traj in f.plan.trajectories.items():
            if vid not in f.drivers:
                continue
            horizon_k = max(horizon_k, int(math.ceil(traj.t[-1] / f.ts - 1e-9)))
        times = np.arange(horizon_k + 1) * f.ts
        rows = {vid: sample_rows(f.plan.trajectories[vid], times) for vid in f.drivers}
        # tick j0 must not be sent from the transit's segment while this thread builds the
        # mission's (a loaded machine can delay it by more than two ticks): in lockstep the
        # clock waits here, and j0 is chosen only once the rows are sampled
        with self.lock, f.clock.held():
            j0 = s.next_tick() + 2
            for vid in f.drivers:
                self.segments[vid] = f.segment(vid, j0, rows[vid], "mission")
            self.end_k = horizon_k
            for vid, seg in self.segments.items():
                if vid in f.controlled and vid not in f.lost:
                    s.set_segment(vid, seg)
            s.mission_start = j0
        f._event("mission_start", f"mission clock started: T = {horizon_k * f.ts:.2f} s",
                 clock_offset=s.clock_of(j0), ts=f.ts, start_tick=j0, realtime=s.realtime)
        wait(f, lambda: s.j >= j0 + self.end_k or not f.controlled,
             (self.end_k + 2) * f.ts * 3 + 10.0, "the end of the mission")
        f._event("mission_end", "trajectories done" + (
            f" ({len(f.lost)} vehicle(s) lost: {', '.join(f.lost)})" if f.lost else ""))

    def splice(self, vehicle_id: str, trajectory: VehicleTrajectory, from_time: float,
               max_slip: float = SPLICE_SLIP) -> int:
        """Fly ``trajectory`` instead of the plan's from mission time ``from_time`` on.

        Samples t_k = k·Ts with t_k ≥ from_time come from ``trajectory`` (sampled at t_k; held
        at its end), earlier ones stay. ``from_time`` must not be before the next tick not yet
        sent by more than ``max_slip`` s: within it the trajectory is flown from the next tick
        k_n (its samples t_k, k ≥ k_n: a suffix of what was checked from ``from_time``; the
        ticks in between keep the old setpoints, which the replan's start prediction assumed
        anyway); the event ``splice`` carries the ``slip`` (s). Beyond it, or when the vehicle
        is not under offboard control, ValueError (a replan never resumes the stream to a
        vehicle the executor holds or lands). Returns the first mission tick k that uses the
        new trajectory.
        """
        f = self.f
        s = f.streamer
        if s is None or s.mission_start is None:
            raise ValueError("the mission clock has not started")
        if vehicle_id not in self.segments:
            raise KeyError(vehicle_id)
        frame = f.drivers[vehicle_id].frame
        assert frame is not None
        with self.lock:
            exp = f.control.get(vehicle_id)
            if f.aborting:  # an interrupt, from the moment it is taken, or an abort
                raise ValueError(f"{vehicle_id} is being brought down with the others")
            if not exp.offboard:
                raise ValueError(f"{vehicle_id} is not under offboard control "
                                 f"({exp.intent}{': ' + exp.reason if exp.reason else ''})")
            k_s = int(math.ceil(from_time / f.ts - 1e-9))
            next_k = s.next_tick() + 1 - s.mission_start
            slip = max(0, next_k - k_s) * f.ts
            if k_s < next_k and (slip > max_slip + 1e-9
                                 or next_k * f.ts > float(trajectory.t[-1]) + 1e-9):
                raise ValueError(f"splice at t={from_time:.3f} s is in the past "
                                 f"(next tick t={next_k * f.ts:.3f} s)")
            k_s = max(k_s, next_k)
            old = self.segments[vehicle_id]
            k_end = max(int(math.ceil(trajectory.t[-1] / f.ts - 1e-9)), k_s)
            times = np.arange(k_s, k_end + 1) * f.ts
            new_rows = sample_rows(trajectory, times)
            keep = old.enu[:k_s] if k_s <= len(old.enu) else np.vstack(
                [old.enu, np.repeat(old.enu[-1:], k_s - len(old.enu), axis=0)])
            enu = np.vstack([keep, new_rows])
            seg = Segment(old.start, enu, to_ned(frame, enu), "mission")
            self.segments[vehicle_id] = seg
            self.end_k = max(self.end_k, len(enu) - 1)
            if vehicle_id in f.controlled and vehicle_id not in f.lost:
                s.set_segment(vehicle_id, seg)
        est = f.drag.get(vehicle_id)
        if est is not None:
            est.reset()  # what pushed it off its plan (a gust) is not drag: a fresh window
        late = f" ({slip:.2f} s after its splice time t={from_time:.2f} s)" if slip else ""
        f._event("splice", f"{vehicle_id}: trajectory replaced from t={k_s * f.ts:.2f} s{late}",
                 vehicle=vehicle_id, from_k=k_s, slip=slip)
        return k_s
