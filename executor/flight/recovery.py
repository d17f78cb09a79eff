"""Vehicles the autopilot took out of offboard control (a fence breach, a failsafe), watched to
the end of the flight and landed by the executor once the autopilot's own action is over.

A vehicle released with a "failsafe"/"fence" report of its own autopilot
(:mod:`executor.flight.watch`), armed, heard, in its autopilot's hold (ArduCopter BRAKE after a
breach, PX4's fence action Hold), is *at rest* once it has held for ``recover_settle`` s and
no longer goes anywhere (its mean position moves slower than ``recover_speed``): its
autopilot's action is over and nobody flies it.
During the mission it is then landed where it is (event ``recover``) if that column is clear —
at least Γ_dis + the landing margin horizontally from every other vehicle's position and from
every sample still to be flown of the others' trajectories — else once the flight brings the
vehicles down, apart (:mod:`executor.flight.separated`). A pilot's vehicle (a mode change
without such a report, a GCS command) is never recovered. One whose failsafe lands or returns
it is waited for until it is down (:meth:`Recovery.wait_released`).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from executor.flight.events import Interrupted
from executor.flight.landing import wander_margin
from executor.flight.waits import down, height

if TYPE_CHECKING:
    from executor.flight.flight import Flight

log = logging.getLogger("executor.flight.flight")

WINDOW = 2.0  # s of positions whose mean must have stopped moving


class Recovery:
    """The recovery watch of one flight (a thread while the mission is flown)."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self._rest_since: dict[str, float] = {}  # vehicle -> clock it was first seen held
        self._track: dict[str, deque[tuple[float, np.ndarray]]] = {}
        self._waiting: set[str] = set()  # said "landing it once its column is clear"
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._landers: list[threading.Thread] = []

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="flight-recovery", daemon=True)
        self._thread.start()

    def stop_watch(self) -> None:
        """No more recoveries during the flight (the bring-down takes over)."""
        self._stop.set()
        t = self._thread
        if t is not None and t.is_alive() and t is not threading.current_thread():
            t.join(timeout=2.0)

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the watch and join the landing commands under way."""
        self.stop_watch()
        for t in self._landers:
            if t.is_alive():
                t.join(timeout=timeout)

    # ---- which vehicles ----------------------------------------------------------------------
    def candidates(self) -> list[str]:
        """Released by their own autopilot, armed, heard, airborne, in its hold mode."""
        f = self.f
        w = f.watch
        out = []
        for vid in sorted(f.lost):
            if vid in w.pilot or vid in w.recovered or vid not in w.failsafed:
                continue
            drv = f.drivers[vid]
            s = drv.state()
            if s.link is None or not s.link.connected or s.link.vehicle_lost:
                continue
            if s.armed and s.mode == drv.autopilot.hold_mode and not down(f, vid, s):
                out.append(vid)
        return out

    def at_rest(self, vid: str, now: float) -> bool:
        """In its hold for ``recover_settle`` s (PX4 overshoots a fence and comes back within
        a few seconds) and no longer going anywhere: over the last :data:`WINDOW` s the mean
        position of the last quarter within ``recover_speed`` × window of the first quarter's
        (PX4 wanders 0.3–0.4 m in a hover, which averages out; its return from an overshoot
        beyond the fence, or a BRAKE still carrying on, does not)."""
        o = self.f.options
        s = self.f.drivers[vid].state()
        since = self._rest_since.setdefault(vid, now)
        window = self._track.setdefault(vid, deque())
        if s.position is not None:
            window.append((now, np.asarray(s.position, float)))
        while window and window[0][0] < now - WINDOW:
            window.popleft()
        if now - since < o.recover_settle or len(window) < 8:
            return False
        pts = np.array([p for _t, p in window])
        q = max(1, len(pts) // 4)
        drift = float(np.linalg.norm(pts[-q:].mean(axis=0) - pts[:q].mean(axis=0)))
        span = window[-1][0] - window[0][0]
        return span > 0.5 * WINDOW and drift < o.recover_speed * span

    def column_clear(self, vid: str) -> str | None:
        """None when ``vid`` may land where it is now; else why not."""
        f = self.f
        p = f.drivers[vid].state().position
        if p is None:
            return "no position"
        want = f.separated.separation + wander_margin(
            [f.mission.vehicle(v).autopilot for v in f.drivers])
        for other, drv in f.drivers.items():
            if other == vid:
                continue
            q = drv.state().position
            if q is not None and math.hypot(q[0] - p[0], q[1] - p[1]) < want:
                return f"{other} is {math.hypot(q[0] - p[0], q[1] - p[1]):.2f} m beside it"
        s = f.streamer
        if s is not None and s.mission_start is not None:
            k_now = max(0, s.next_tick() - s.mission_start)
            for other, seg in f.mission_segments.items():
                if other == vid or other in f.lost:
                    continue
                rows = seg.enu[min(k_now, len(seg.enu) - 1):, 0:2]
                d = np.hypot(rows[:, 0] - p[0], rows[:, 1] - p[1])
                if len(d) and float(d.min()) < want:
                    return f"{other}'s trajectory passes {float(d.min()):.2f} m beside it"
        return None

    # ---- the watch -----------------------------------------------------------------------------
    def _run(self) -> None:
        f = self.f
        while not self._stop.is_set() and not f.aborting:
            try:
                self._poll()
            except Exception:  # noqa: BLE001 - the watch must survive anything
                log.exception("recovery watch failed")
            self._stop.wait(0.1 / f.clock.speedup)

    def _poll(self) -> None:
        f = self.f
        now = f.clock.now()
        for vid in self.candidates():
            if not self.at_rest(vid, now):
                continue
            why = self.column_clear(vid)
            if why is not None:
                if vid not in self._waiting:
                    self._waiting.add(vid)
                    f._event("recover_wait", f"{vid}: stopped in {f.drivers[vid].state().mode} "
                             f"by its autopilot; landing it once its column is clear ({why})",
                             level="warning", vehicle=vid, reason=why)
                continue
            self.recover(vid, "its autopilot's action is over")

    def recover(self, vid: str, why: str) -> None:
        """Land ``vid`` where it is (event ``recover``), on a thread of its own."""
        f = self.f
        s = f.drivers[vid].state()
        f.watch.recovered.add(vid)
        f._event("recover", f"{vid}: left in {s.mode} by its autopilot ({f.lost[vid]}), {why}, "
                 f"nobody flying it: landing it too", level="warning", vehicle=vid,
                 height=height(f, vid, s))

        def land() -> None:
            try:
                f.lander.land_one(vid, "recovered")
            except Interrupted:
                pass
            except Exception:  # noqa: BLE001
                log.exception("recovering %s failed", vid)

        t = threading.Thread(target=land, name=f"recover-{vid}", daemon=True)
        self._landers.append(t)
        t.start()

    def recovering(self) -> list[str]:
        """Recovered vehicles not yet confirmed disarmed on the ground."""
        f = self.f
        return sorted(v for v in f.watch.recovered if v not in f.lander.confirmed
                      and f.watch.ours(v))

    def wait_released(self) -> None:
        """Wait for vehicles their own autopilot took that are coming down by themselves
        (LAND, RTL), heard and airborne, until each is disarmed on the ground
        (``land_timeout``); progress every ``progress_period``. A pilot's are not waited for."""
        f = self.f
        o = f.options
        w = f.watch

        def pending() -> list[str]:
            out = []
            for vid in sorted(f.lost):
                if vid in w.pilot or vid in w.recovered or vid not in w.failsafed:
                    continue
                s = f.drivers[vid].state()
                if s.link is None or not s.link.connected or s.link.vehicle_lost:
                    continue
                if s.armed or not (down(f, vid, s) or s.on_ground):
                    out.append(vid)
            return out

        waiting = pending()
        if not waiting:
            return
        f._event("released_wait", "waiting for " + ", ".join(
            f"{v} ({f.drivers[v].state().mode}: {f.lost[v]})" for v in waiting)
            + " to come down by its autopilot's failsafe", vehicles=waiting)
        deadline = f.clock.now() + o.land_timeout
        next_progress = f.clock.now() + o.progress_period
        while waiting:
            f.interrupts.check(3)
            now = f.clock.now()
            if now > deadline:
                f._event("land_timeout", "not confirmed disarmed on the ground after "
                         f"{o.land_timeout:.0f} s: " + ", ".join(waiting), level="error")
                return
            if now >= next_progress:
                next_progress = now + o.progress_period
                hs = {v: height(f, v) for v in waiting}
                f._event("landing_progress", "landing: " + ", ".join(
                    f"{v} {h:.1f} m" if math.isfinite(h) else f"{v} ?" for v, h in hs.items()),
                    heights={v: (h if math.isfinite(h) else None) for v, h in hs.items()})
            self._stop.wait(0.05 / f.clock.speedup)
            waiting = pending()
