"""The monitor's bus side: statuses and events out, statuses in, task progress."""


from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from executor.bus.bus import BusError, status_from_state
from executor.bus.messages import BusEvent, Progress, TrajectoryMessage, VehicleStatus
from executor.monitor.options import (
    _BUS_KIND,
    _SEVERITY,
)
from planning.replan import (
    DroneState,
    service_window,
)
from planning.trajectory import VehicleTrajectory

log = logging.getLogger(__name__)


class _Publishing:
    """Bus output and input of the monitor (a part of :class:`Monitor`)."""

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
        if ev.kind == "mission_start" and self.replanner.remote is not None:
            self.replanner.remote.renice(self.options.worker_nice_in_flight)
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

