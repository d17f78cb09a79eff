"""Bringing the vehicles down: the settled home hold after the mission, and every way a
flight ends (mission complete, interrupt, abort) — disarm the ones on the ground, hold then
land the others — apart, keeping Γ_dis (:mod:`executor.flight.separated`) —, recover the ones
a failsafe of their own autopilot left hovering, confirm each disarmed on the ground, and say
which are not."""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

from executor.flight.events import Interrupted
from executor.flight.gates import SettleGate
from executor.flight.waits import down, height, parallel
from vehicles.autopilots import CommandError
from vehicles.state import LandedState

if TYPE_CHECKING:
    from executor.flight.flight import Flight

log = logging.getLogger("executor.flight.flight")


class BringDown:
    """The end of one flight."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.done = False
        self.airborne_at_end: list[str] = []

    def finish(self) -> None:
        """Hold at the last sample (home) until every drone has settled in its home box (at
        least ``home_hold``, at most ``settle_timeout``), then land and disarm."""
        f = self.f
        f.phase = "settle"
        o = f.options
        vids = [v for v in sorted(f.controlled) if v not in f.lost]
        boxes = {v: (f.mission.vehicle(v).home.lo, f.mission.vehicle(v).home.hi)
                 for v in vids}
        gate = SettleGate(boxes, window=o.settle_window, max_speed=o.settle_max_speed)
        t0 = f.clock.now()
        while True:
            f.interrupts.check()
            vids = [v for v in vids if v not in f.lost]
            for vid in vids:
                s = f.drivers[vid].state()
                gate.add(vid, s.position_time, s.position)
            elapsed = f.clock.now() - t0
            if elapsed >= o.home_hold and all(gate.settled(v) for v in vids):
                break
            if elapsed > max(o.settle_timeout, o.home_hold):
                late = [gate.describe(v) for v in vids if not gate.settled(v)]
                f._event("settle_timeout", "landing without a settled home hold after "
                         f"{elapsed:.1f} s: " + "; ".join(late), level="warning")
                break
            f.clock.poll()
        self.bring_down("mission complete", hold_first=False)

    def targets(self) -> list[str]:
        """The vehicles the executor must bring down: armed (or being armed) by it, not
        released to a pilot or failsafe."""
        f = self.f
        return sorted(v for v in (f.controlled | f.takeoff.arm_sent) if v not in f.lost)

    def safe(self, reason: str) -> None:
        """:meth:`bring_down` (hold first) that never raises."""
        try:
            self.bring_down(reason, hold_first=True)
        except Exception:  # noqa: BLE001 - landing must still be tried
            log.exception("bringing the vehicles down failed")
            self.done = True

    def bring_down(self, reason: str, *, hold_first: bool) -> None:
        """Disarm the vehicles still on the ground; hold (``hold_first`` and interrupt level
        < 2) then land the others; confirm every one disarmed on the ground. Never raises:
        a 3rd interrupt stops the wait (event ``exit``)."""
        f = self.f
        if self.done:
            return
        self.done = True
        f.set_aborting()
        f.recovery.stop_watch()
        vids = sorted(set(self.targets()) | set(f.recovery.recovering()))
        orphans = self.orphans()
        if not vids and not orphans:
            try:
                f.recovery.wait_released()
            except Interrupted:
                pass
            self.report_end([], reason)
            f.safeguards.restore()
            return
        for vid in orphans:
            f.watch.recovered.add(vid)
            f._event("recover", f"{vid}: left in {f.drivers[vid].state().mode} by its "
                     f"autopilot ({f.lost[vid]}), nobody flying it: landing it too",
                     level="warning", vehicle=vid)
        vids = sorted(set(vids) | set(orphans))
        f.separated.start_meter()
        try:
            vids = self._land_all(vids, orphans, reason, hold_first)
            f.recovery.wait_released()
        except Interrupted:
            pass  # level 3: stop waiting
        f.separated.stop_meter(vids)
        self.report_end(vids, reason)
        try:
            f.safeguards.restore()
        except Exception:  # noqa: BLE001 - a parameter must never hide the end of a flight
            log.exception("restoring the GCS-loss failsafes failed")

    def _land_all(self, vids: list[str], orphans: list[str], reason: str,
                  hold_first: bool) -> list[str]:
        f = self.f
        lander = f.lander
        ground, air = self.split_ground([v for v in vids if v not in orphans])
        for vid, r in parallel(f, self.disarm_on_ground, ground).items():
            if r is False:
                air.append(vid)  # refused: it is not down after all, land it
        if air and hold_first and f.interrupt_level < 2 and f.phase != "landing":
            air = lander.hold(air, reason)
        air = sorted(set(air) | set(orphans))
        if air:
            f.separated.land(air, reason)
        lander.wait_down(vids)
        for _round in range(2):  # one a failsafe took while it came down: land it again
            more = self.orphans()
            if not more:
                break
            for vid in more:
                f.watch.recovered.add(vid)
                f._event("recover", f"{vid}: left in {f.drivers[vid].state().mode} "
                         f"by its autopilot while landing ({f.lost[vid]}): landing "
                         "it again", level="warning", vehicle=vid)
            f.separated.land(more, "again, after its autopilot's failsafe")
            lander.wait_down(more)
            vids = sorted(set(vids) | set(more))
        return vids

    def orphans(self) -> list[str]:
        """Released vehicles a failsafe of their own autopilot left hovering in its hold mode
        (a geofence breach, an offboard-loss failsafe to Hold: the release came with a
        "failsafe"/"fence" STATUSTEXT), armed, still heard, not taken by a pilot since (a GCS
        command, a mode of the pilot's): at the end of the flight the executor lands them, as
        their operator would, rather than leave them hovering. A mode change without a
        failsafe report is a pilot's: left alone."""
        return self.f.recovery.candidates()

    def split_ground(self, vids: list[str]) -> tuple[list[str], list[str]]:
        """On the ground by the autopilot's landed state (EXTENDED_SYS_STATE ON_GROUND: the
        estimate drifts after touchdown), by height only when it reports none."""
        f = self.f
        ground, air = [], []
        for vid in vids:
            s = f.drivers[vid].state()
            if s.landed == LandedState.ON_GROUND:
                ground.append(vid)
                continue
            h = height(f, vid, s)
            if s.landed == LandedState.UNDEFINED and not s.armed and \
                    (not math.isfinite(h) or h < 0.3):
                ground.append(vid)
            else:
                air.append(vid)
        return ground, air

    def disarm_on_ground(self, vid: str) -> bool:
        """Disarm a vehicle that never left the ground; False if refused (then it is landed)."""
        f = self.f
        drv = f.drivers[vid]
        f.control.set(vid, "disarm", None, f.clock.now(), "on the ground")
        if f.streamer is not None:
            f.streamer.set_segment(vid, None)
        if not drv.state().armed and vid not in f.controlled:
            return True
        try:
            drv.disarm()
        except CommandError as exc:
            f._event("disarm_refused", f"{vid}: {exc}: landing it instead", level="warning",
                     vehicle=vid)
            return False
        return True

    def airborne(self) -> list[str]:
        """Every vehicle not known to be disarmed on the ground, with what it reports."""
        f = self.f
        out = []
        for vid, drv in f.drivers.items():
            s = drv.state()
            if s.link is None or not s.link.connected:
                continue  # never heard of: never armed by us
            if s.armed or not down(f, vid, s) and not s.on_ground:
                out.append(vid)
        return out

    def report_end(self, vids: list[str], reason: str) -> None:
        """``landed`` (the ones confirmed down), and ``exit`` / ``not_landed`` naming every
        vehicle still airborne with its mode and height."""
        f = self.f
        airborne = self.airborne()
        self.airborne_at_end = airborne
        f.phase = "done"
        landed = [v for v in vids if v not in airborne]
        if landed:
            f._event("landed", f"landed and disarmed: {', '.join(landed)}")
        if not airborne:
            if not vids:
                f._event("safe", "no vehicle was armed: nothing to land")
            return
        parts = []
        for vid in airborne:
            s = f.drivers[vid].state()
            h = height(f, vid, s)
            whose = f" (released: {f.lost[vid]})" if vid in f.lost else ""
            parts.append(f"{vid} ({s.mode}{' armed' if s.armed else ''}, "
                         f"{h:.1f} m{whose})" if math.isfinite(h) else f"{vid} ({s.mode})")
        if f.interrupt_level >= 3:
            f._event("exit", "exiting with " + ", ".join(parts) + " still airborne: "
                     "their own modes (LAND goes on landing) and failsafes (offboard and "
                     "data-link loss) take over", level="error", vehicles=airborne)
        else:
            f._event("not_landed", "still airborne: " + ", ".join(parts), level="error",
                     vehicles=airborne)
