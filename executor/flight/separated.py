"""Separated holds and landings on the vehicles (the geometry is :mod:`executor.flight.landing`).

* Before a hold: each vehicle's stopping path in its autopilot's hold is predicted from its
  real position and velocity; one whose path would come within Γ_dis of another's brakes under
  offboard control instead (event ``hold_offboard``).
* A vehicle lands straight down when its column is at least Γ_dis + 0.3 m from the others';
  a site it must fly to keeps Γ_dis plus what two vehicles wander in hover and while landing
  (:func:`executor.flight.landing.wander_margin`: 0.9 m for PX4, 0.4 m ArduCopter).
* Landing, in rounds (at most three): landing sites from the vehicles' real positions (at
  level 2 and while moving, from where their hold would stop them); each vehicle with a move
  flies there at its height, one at a time, under offboard control (a position setpoint
  stream; event ``landing_move``); then every vehicle whose column is clear is landed at once;
  one with another vehicle within Γ_dis of its column is not (``descent_refused``: it holds,
  and is tried again once the others are down).
* Over the whole bring-down every pair's least 3-D distance is measured from the vehicles'
  telemetry, 20 samples per vehicle second (a vehicle that touched down — disarmed on the
  ground, or told to land and on the ground by its land detector — counts where it stood then:
  on the ground it does not move, its estimate drifts); event ``landing_separation`` at
  the end:
  ``separation`` (Γ_dis, m), ``min_m`` (the least of all pairs, m, None with fewer than two
  vehicles), ``ok`` (min_m ≥ Γ_dis), ``pairs`` (a list of ``{"a", "b", "min_m", "clock",
  "t"}``: clock = executor clock s, t = mission time s or None before the mission clock).
"""

from __future__ import annotations

import logging
import math
import threading
from typing import TYPE_CHECKING

import numpy as np

from executor.flight.landing import (
    OFFBOARD_BRAKE,
    LandingPlan,
    SeparationMeter,
    choose_holds,
    column_blocker,
    hold_drift,
    plan_landing,
    wander_margin,
)
from executor.flight.streamer import brake_rows, hold_rows, line_rows
from executor.flight.waits import wait_state
from vehicles.autopilots import CommandError
from vehicles.state import LandedState

if TYPE_CHECKING:
    from executor.flight.flight import Flight

log = logging.getLogger("executor.flight.flight")

ROUNDS = 3
#: over Γ_dis, a vehicle lands straight down (its column is apart from the others'); one that
#: must move gets a site with the full wander margin
STRAIGHT_MARGIN = 0.3
ARRIVE = 0.5  # m and m/s: at a landing site's point above it (PX4 wanders 0.3–0.4 m)


class SeparatedLanding:
    """Keeps Γ_dis in every hold and landing the executor commands."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.separation = float(flight.mission.safety.separation)
        self.meter: SeparationMeter | None = None
        self._meter_stop = threading.Event()
        self._meter_thread: threading.Thread | None = None
        self._touched: set[str] = set()  # touched down in this landing (touchdown event)

    def touched_down(self, vid: str) -> None:
        self._touched.add(vid)

    # ---- what the vehicles are -------------------------------------------------------------
    def _position(self, vid: str) -> np.ndarray | None:
        s = self.f.drivers[vid].state()
        if s.position is None or s.link is None or not s.link.connected or \
                s.link.vehicle_lost:
            return None
        return np.asarray(s.position, float)

    def _others(self, vids: list[str]) -> dict[str, np.ndarray]:
        """Every other vehicle heard from, where it is (on the ground, lost, a pilot's)."""
        out = {}
        for vid in self.f.drivers:
            if vid in vids:
                continue
            p = self._position(vid)
            if p is not None:
                out[vid] = p
        return out

    def _model(self, vid: str):
        return hold_drift(self.f.mission.vehicle(vid).autopilot)

    def _margin(self, vids: list[str]) -> float:
        """Landing sites: what two vehicles side by side can wander towards each other."""
        return wander_margin([self.f.mission.vehicle(v).autopilot for v in vids])

    def _hold_margin(self, vids: list[str]) -> float:
        """Holds: the prediction's own error, one vehicle's wander."""
        return wander_margin([self.f.mission.vehicle(v).autopilot for v in vids], base=0.1,
                             pairs=1)

    # ---- holds -------------------------------------------------------------------------------
    def hold_modes(self, vids: list[str]) -> dict[str, bool]:
        """True: ``vid`` may take its autopilot's hold; False: it brakes under offboard."""
        pos, vel, models = {}, {}, {}
        for vid in vids:
            s = self.f.drivers[vid].state()
            if s.position is None:
                continue
            pos[vid] = np.asarray(s.position, float)
            vel[vid] = np.asarray(s.velocity if s.velocity is not None else np.zeros(3), float)
            models[vid] = self._model(vid)
        modes = choose_holds(pos, vel, models, self.separation,
                             fixed=list(self._others(vids).values()),
                             margin=self._hold_margin(vids))
        return {vid: modes.get(vid, True) for vid in vids}

    def brake(self, vid: str, reason: str, restart: bool = True) -> None:
        """Hold ``vid`` under offboard control: a braking setpoint stream to rest (already
        streamed unless ``restart``)."""
        f = self.f
        s = f.drivers[vid].state()
        if f.streamer is None or s.position is None:
            return
        f.expect(vid, "offboard", "separated hold")
        if restart or f.streamer.segments.get(vid) is None:
            rows = brake_rows(s.position, s.velocity, s.attitude.yaw, OFFBOARD_BRAKE.decel,
                              f.ts)
            f.streamer.set_segment(vid, f.segment(vid, f.streamer.next_tick(), rows, "hold"))
        f._event("hold_offboard", f"{vid}: holding under offboard control: {reason}",
                 level="warning", vehicle=vid, reason=reason)

    # ---- landing -----------------------------------------------------------------------------
    def land(self, air: list[str], reason: str) -> None:
        """Bring ``air`` down apart (module docstring); returns once each was landed or
        refused for good. Raises Interrupted at level 3."""
        f = self.f
        remaining = [v for v in air if f.watch.ours(v)]
        for rnd in range(ROUNDS):
            if not remaining:
                return
            plan = self._plan(remaining, moving=f.interrupt_level >= 2)
            if plan.moves or plan.refused:
                f._event("landing_plan", "landing sites: " + "; ".join(
                    plan.describe(v) for v in remaining), vehicles=remaining,
                    sites={v: {"how": s.how, "x": float(s.point[0]), "y": float(s.point[1])}
                           for v, s in plan.sites.items()}, refused=dict(plan.refused))
            why_land = reason if f.interrupt_level < 2 else "landing now"
            # straight down at once (the moves' ways keep clear of their columns), then
            # each move, one at a time, then the movers
            straight = [v for v in remaining if v in plan.sites and not plan.sites[v].move]
            cleared, refused = self._cleared(straight)
            if cleared:
                f.lander.land(cleared, why_land)
            moved = []
            for vid in plan.moves:
                f.interrupts.check(3)
                if f.watch.ours(vid):
                    self._fly_to(vid, plan.sites[vid].via, plan.sites[vid].how,
                                 f.interrupt_level >= 2)
                    moved.append(vid)
            ok_moved, refused_moved = self._cleared(moved)
            refused.update(refused_moved)
            if ok_moved:
                f.lander.land(ok_moved, why_land)
            cleared += ok_moved
            for vid, why in plan.refused.items():
                refused[vid] = why
            for vid in refused:
                self._hold_refused(vid, refused[vid], last=rnd == ROUNDS - 1)
            remaining = [v for v in refused if f.watch.ours(v)]
            if remaining and cleared:
                f.lander.wait_down(cleared)  # the others come down first, then again

    def _plan(self, vids: list[str], moving: bool) -> LandingPlan:
        f = self.f
        pos = {}
        for vid in vids:
            s = f.drivers[vid].state()
            if s.position is None:
                continue
            p = np.asarray(s.position, float)
            if moving and s.velocity is not None:  # where its landing's braking stops it
                v = np.asarray(s.velocity, float)
                model = self._model(vid)
                p = model.path(p, v, np.array([model.duration(float(np.linalg.norm(v)))]))[0]
            pos[vid] = p
        m = f.mission
        ground = {v: f.ground_z.get(v, 0.0) for v in pos}
        homes = None if moving else {v: (m.vehicle(v).home.lo, m.vehicle(v).home.hi)
                                     for v in pos}
        plan = plan_landing(pos, ground, self.separation, homes=homes,
                            workspace=(m.world.workspace.lo, m.world.workspace.hi),
                            obstacles=[(o.lo, o.hi) for o in m.obstacles],
                            fixed=list(self._others(vids).values()),
                            margin=self._margin(vids), edge=self._hold_margin(vids) + 0.2,
                            straight_margin=STRAIGHT_MARGIN)
        for vid in vids:
            if vid not in pos:
                plan.refused[vid] = "no position"
        return plan

    def _cleared(self, vids: list[str]) -> tuple[list[str], dict[str, str]]:
        """The vehicles whose column is clear of every other vehicle now."""
        everyone = {v: self._position(v) for v in self.f.drivers}
        ok, refused = [], {}
        for vid in vids:
            p = everyone.get(vid)
            if p is None:
                ok.append(vid)  # nothing to check with: its own land is the safest
                continue
            blocker = column_blocker(vid, p, {o: q for o, q in everyone.items()
                                              if q is not None and o != vid}, self.separation)
            if blocker is None:
                ok.append(vid)
            else:
                refused[vid] = f"{blocker[0]} is {blocker[1]:.2f} m beside its column"
        return ok, refused

    def _hold_refused(self, vid: str, why: str, last: bool) -> None:
        f = self.f
        f._event("descent_refused", f"{vid}: not descending ({why}): holding"
                 + ("" if not last else "; its pilot must bring it down"),
                 level="error" if last else "warning", vehicle=vid, reason=why)
        s = f.drivers[vid].state()
        if f.control.get(vid).offboard or s.mode == f.drivers[vid].autopilot.hold_mode:
            return  # holding already (under offboard control, or in its hold mode)
        f.expect(vid, "hold", why)
        f.watch.held.add(vid)
        try:
            f.drivers[vid].hold()
        except CommandError as exc:
            f._event("hold_failed", f"{vid}: {exc}", level="error", vehicle=vid)

    def _fly_to(self, vid: str, via: np.ndarray, how: str, fast: bool) -> bool:
        """Fly ``vid`` to ``via`` under offboard control (entering it again from a hold);
        True once there (mean within 0.3 m, slower than 0.3 m/s)."""
        f = self.f
        drv = f.drivers[vid]
        s = drv.state()
        if f.streamer is None or s.position is None:
            return False
        lim = f.mission.vehicle(vid).limits
        frac = 1.0 if fast else f.options.transit_speed
        v_h = frac * float(min(lim.velocity.hi[:2].min(), -lim.velocity.lo[:2].max()))
        a_h = frac * float(min(lim.acceleration.hi[:2].min(), -lim.acceleration.lo[:2].max()))
        yaw = s.attitude.yaw
        start = f.streamer.next_tick() + 1
        rows = np.vstack([hold_rows(s), line_rows(s.position, via, yaw, yaw, v_h, a_h, f.ts)])
        f._event("landing_move", f"{vid}: to ({via[0]:.2f}, {via[1]:.2f}) at "
                 f"{via[2]:.1f} m ({how}), then down", vehicle=vid, to=[float(x) for x in via],
                 how=how)
        f.streamer.set_segment(vid, f.segment(vid, start, rows, "landing"))
        if not f.control.get(vid).offboard or not s.offboard:
            f.expect(vid, "offboard", f"to its landing site ({how})")
            try:
                drv.enter_offboard(lambda: f.streamer.stream_age(vid))
            except CommandError as exc:
                f._event("landing_move", f"{vid}: cannot fly to its landing site ({exc}): "
                         "landing where it is", level="warning", vehicle=vid)
                return False
            # its heartbeat shows the offboard mode before anything else is commanded (a
            # LAND sent before it would see that mode change as somebody else's)
            if not wait_state(f, vid, lambda st: st.offboard, 2.5 + f.options.land_confirm):
                f._event("landing_move", f"{vid}: does not show {drv.autopilot.offboard_mode}"
                         ": landing where it is", level="warning", vehicle=vid)
                return False
            # the stream restarts from the hold row at where it is now
            s = drv.state()
            rows = np.vstack([hold_rows(s), line_rows(s.position, via, yaw, yaw, v_h, a_h,
                                                      f.ts)])
            start = f.streamer.next_tick() + 1
            f.streamer.set_segment(vid, f.segment(vid, start, rows, "landing"))
        duration = len(rows) * f.ts
        end = start + len(rows) - 1
        lander = f.lander

        def there(st) -> bool:
            lander.progress(sorted(lander.landing - lander.confirmed))  # the others' descent
            if not f.watch.ours(vid):
                return True
            streamed = f.streamer is not None and f.streamer.j >= end  # the whole way sent
            return streamed and st.position is not None and float(
                np.linalg.norm(np.asarray(st.position) - via)) < ARRIVE and (
                st.velocity is None or float(np.linalg.norm(st.velocity)) < ARRIVE)

        arrived = wait_state(f, vid, there, duration + 10.0)
        if not arrived:
            f._event("landing_move", f"{vid}: not at its landing site after "
                     f"{duration + 10.0:.0f} s", level="warning", vehicle=vid)
        return arrived

    # ---- the separation kept -----------------------------------------------------------------
    def start_meter(self) -> None:
        if self._meter_thread is not None:
            return
        self.meter = SeparationMeter()
        self._touched.clear()
        self._meter_stop.clear()
        self._meter_thread = threading.Thread(target=self._run_meter, name="landing-separation",
                                              daemon=True)
        self._meter_thread.start()

    def _run_meter(self) -> None:
        f = self.f
        meter = self.meter
        assert meter is not None
        period = 0.05 / f.clock.speedup
        grounded: dict[str, np.ndarray] = {}  # where each stands since its touchdown
        lander = getattr(f, "lander", None)
        landing = lander.landing if lander is not None else set()  # LAND commanded
        while not self._meter_stop.is_set():
            positions = {}
            for vid, drv in f.drivers.items():
                if vid in grounded:
                    positions[vid] = grounded[vid]
                    continue
                p = self._position(vid)
                if p is None:
                    continue
                positions[vid] = p
                s = drv.state()
                if s.landed == LandedState.ON_GROUND and (
                        not s.armed or vid in self._touched or vid in landing):
                    # on the ground it does not move: its estimate drifts (PX4: up to 1.2 m).
                    # Landing by our command, its land detector's ON_GROUND is its touchdown:
                    # the disarm that confirms it may come seconds later, the estimate
                    # drifted by then
                    grounded[vid] = p
            meter.add(f.clock.now(), positions)
            self._meter_stop.wait(period)

    def stop_meter(self, vids: list[str]) -> None:
        """Stop measuring; event ``landing_separation`` (module docstring)."""
        t = self._meter_thread
        if t is None or self.meter is None:
            return
        self._meter_stop.set()
        t.join(timeout=2.0)
        self._meter_thread = None
        f = self.f
        offset = math.nan
        s = f.streamer
        if s is not None and s.mission_start is not None:
            offset = s.clock_of(s.mission_start)
        pairs = []
        for row in self.meter.as_fields():
            clock = float(row.pop("t"))
            row["clock"] = round(clock, 3)
            row["t"] = None if not math.isfinite(offset) else round(clock - offset, 3)
            pairs.append(row)
        least = self.meter.minimum()
        if least is None:
            return
        (a, b), d, clock = least
        ok = d >= self.separation - 1e-9
        when = "" if not math.isfinite(offset) else f" at t = {clock - offset:.2f} s"
        f._event("landing_separation", f"landing separation: least {d:.2f} m ({a}–{b}{when});"
                 f" Γ_dis {self.separation:g} m" + ("" if ok else ": closer than Γ_dis"),
                 level="info" if ok else "error", separation=self.separation, min_m=round(d, 3),
                 ok=ok, pairs=pairs, vehicles=vids)

    def stop(self) -> None:
        """Join the meter thread (closing)."""
        self._meter_stop.set()
        t = self._meter_thread
        if t is not None and t.is_alive() and t is not threading.current_thread():
            t.join(timeout=2.0)

