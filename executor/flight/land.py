"""Holding and landing vehicles (apart: :mod:`executor.flight.separated`), and confirming each
one disarmed on the ground from its own telemetry (HEARTBEAT armed flag, EXTENDED_SYS_STATE
landed state), with its height reported every ``progress_period`` (events
``landing_progress``, ``touchdown``, ``disarmed``). A vehicle refusing LAND is retried
``land_attempts`` times, then reported by name."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from executor.flight.landing import OFFBOARD_BRAKE
from executor.flight.streamer import brake_rows
from executor.flight.waits import down, height, parallel, sleep_unless
from vehicles.autopilots import CommandError

if TYPE_CHECKING:
    from executor.flight.flight import Flight


class Lander:
    """Hold, land and wait for disarm."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.confirmed: set[str] = set()  # confirmed disarmed on the ground (once each)
        self.touched: set[str] = set()  # touched down (its landed state)
        self.landing: set[str] = set()  # LAND commanded
        self._next_progress = -math.inf

    def progress(self, vids: list[str], force: bool = False) -> None:
        """``landing_progress`` (each vehicle's height, or "on the ground") at most every
        ``progress_period``."""
        f = self.f
        now = f.clock.now()
        if not vids or (now < self._next_progress and not force):
            return
        self._next_progress = now + f.options.progress_period
        heights = {v: height(f, v) for v in vids}
        f._event("landing_progress", "landing: " + ", ".join(
            f"{v} on the ground" if v in self.touched else
            f"{v} {max(h, 0.0):.1f} m" if math.isfinite(h) else f"{v} ?"
            for v, h in heights.items()),
            heights={v: (h if math.isfinite(h) else None) for v, h in heights.items()})

    def hold(self, vids: list[str], reason: str) -> list[str]:
        """Hold mode for each (offboard brakes first); waits ``interrupt_hold`` unless a 2nd
        interrupt comes. Returns the vehicles to land."""
        f = self.f
        f.phase = "hold"
        f._event("hold", f"holding {', '.join(vids)}: {reason}", level="warning")
        if f.streamer is not None:  # brake under offboard control at once (the mission
            self.brake(vids, f.streamer.next_tick())  # stops here)
        modes = f.separated.hold_modes(vids)

        def one(vid: str) -> None:
            drv = f.drivers[vid]
            if not modes.get(vid, True):
                f.separated.brake(vid, f"its {drv.autopilot.hold_mode} would drift within "
                                       f"Γ_dis {f.separated.separation:g} m of another vehicle",
                                  restart=False)
                return
            f.expect(vid, "hold", reason)
            f.watch.held.add(vid)
            try:
                drv.hold()  # the braking stream goes on until the hold mode takes over
            finally:
                if f.streamer is not None:
                    f.streamer.set_segment(vid, None)

        for vid, r in parallel(f, one, vids).items():
            if isinstance(r, Exception):
                f._event("hold_failed", f"{vid}: {r}: landing it at once", level="error",
                         vehicle=vid)
        sleep_unless(f, f.options.interrupt_hold, 2)
        f.interrupts.check(3)
        return [v for v in vids if v not in f.lost]

    def brake(self, vids: list[str], start: int) -> None:
        """From streamer tick ``start`` on, each of ``vids`` brakes to rest from where its
        telemetry says it is (:func:`brake_rows`, heading held)."""
        f = self.f
        for vid in vids:
            s = f.drivers[vid].state()
            if f.streamer is not None and s.position is not None:
                f.streamer.set_segment(vid, f.segment(vid, start, brake_rows(
                    s.position, s.velocity, s.attitude.yaw, OFFBOARD_BRAKE.decel, f.ts),
                    "hold"))

    def land(self, vids: list[str], reason: str) -> None:
        """LAND each of ``vids`` (in parallel), confirmed by its heartbeat's mode, retried
        ``land_attempts`` times; a vehicle that refuses them all is reported by name."""
        f = self.f
        f.phase = "landing"
        f._event("land", f"landing {', '.join(vids)}: {reason}")
        self.landing.update(vids)
        self.progress(sorted(self.landing - self.confirmed), force=True)
        parallel(f, lambda vid: self.land_one(vid, reason), vids)

    def land_one(self, vid: str, reason: str) -> None:
        """LAND ``vid``, confirmed by its heartbeat, ``land_attempts`` times at most."""
        f = self.f
        o = f.options
        drv = f.drivers[vid]
        ap = drv.autopilot
        last = ""
        for attempt in range(1, max(1, o.land_attempts) + 1):
            f.interrupts.check(3)
            f.expect(vid, "land", reason)
            try:
                drv.land()
            except CommandError as exc:
                last = str(exc)
                f._event("land_retry", f"{vid}: LAND refused (attempt {attempt}): "
                         f"{exc}", level="warning", vehicle=vid)
            else:
                deadline = f.clock.now() + o.land_confirm
                while f.clock.now() < deadline:
                    s = drv.state()
                    if s.mode in (ap.land_mode, ap.rtl_mode) or not s.armed \
                            or not f.watch.ours(vid):
                        if f.streamer is not None:
                            f.streamer.set_segment(vid, None)
                        return
                    f.clock.poll()
                last = f"accepted, but the vehicle still reports {drv.state().mode}"
                f._event("land_retry", f"{vid}: LAND {last} (attempt {attempt})",
                         level="warning", vehicle=vid)
            t_next = f.clock.now() + o.land_retry
            while f.clock.now() < t_next:
                f.interrupts.check(3)
                f.clock.poll()
        if f.streamer is not None:
            f.streamer.set_segment(vid, None)
        s = drv.state()
        f._event("land_refused", f"{vid}: refused LAND {o.land_attempts} "
                 f"times ({last}); still {s.mode}{' armed' if s.armed else ''} at "
                 f"{height(f, vid, s):.1f} m: its own failsafe or its pilot must "
                 "bring it down", level="error", vehicle=vid)

    def wait_down(self, vids: list[str]) -> None:
        """Wait until every one of ``vids`` is disarmed on the ground (its own telemetry),
        disarming one that stays armed on the ground; progress every ``progress_period``."""
        f = self.f
        o = f.options
        pending = [v for v in vids if f.watch.ours(v) and v not in self.confirmed]
        touched: dict[str, float] = {}
        disarm_sent: set[str] = set()
        deadline = f.clock.now() + o.land_timeout
        while pending:
            f.interrupts.check(3)
            now = f.clock.now()
            for vid in list(pending):
                if not f.watch.ours(vid):  # taken over meanwhile: not ours any more
                    pending.remove(vid)
                    continue
                drv = f.drivers[vid]
                s = drv.state()
                is_down = down(f, vid, s)
                if is_down and vid not in touched:
                    touched[vid] = now
                    self.touched.add(vid)
                    f.separated.touched_down(vid)
                    f._event("touchdown", f"{vid}: on the ground", vehicle=vid,
                             landed=s.landed.name, height=height(f, vid, s))
                if not s.armed and (is_down or s.on_ground):
                    pending.remove(vid)
                    self.confirmed.add(vid)
                    f.controlled.discard(vid)
                    f.control.set(vid, "none", None, now, "disarmed on the ground")
                    h = height(f, vid, s)
                    drift = "" if not math.isfinite(h) or abs(h) < 0.15 else (
                        f" (its height estimate reads {h:+.2f} m above its takeoff ground: "
                        "the estimate's drift, it stands on the ground)")
                    f._event("disarmed", f"{vid}: disarmed on the ground{drift}", vehicle=vid,
                             landed=s.landed.name, height=h)
                elif is_down and s.armed and vid not in disarm_sent \
                        and now - touched[vid] > o.disarm_wait:
                    disarm_sent.add(vid)
                    f.control.set(vid, "disarm", None, now, "on the ground")
                    try:
                        drv.disarm()
                    except CommandError as exc:
                        f._event("disarm_failed", str(exc), level="error", vehicle=vid)
            if not pending:
                break
            self.progress(pending)
            if now > deadline:
                f._event("land_timeout", "not confirmed disarmed on the ground after "
                         f"{o.land_timeout:.0f} s: " + ", ".join(pending), level="error")
                break
            time.sleep(0.02)
