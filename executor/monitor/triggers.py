"""The monitor's watch loop: losses, bus/MAVLink cross-checks, deviation and forecast
triggers (paper §4.3)."""


from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from executor.bus.bus import status_contradicts
from executor.bus.messages import VehicleStatus
from executor.monitor.options import (
    _Trigger,
    replan_caps,
)
from executor.monitor.prediction import best_lag, forecast_specs

log = logging.getLogger(__name__)

#: wall seconds: the least time without a status or position before a vehicle is lost
MIN_LOST_WALL = 1.0


class _Triggers:
    """The watch loop and the replan triggers (a part of :class:`Monitor`)."""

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

    def _lost_after(self) -> float:
        """Vehicle seconds without a status or a position before a vehicle is lost:
        ``lost_timeout``, but never less than :data:`MIN_LOST_WALL` of wall time — in a
        simulation at ×K the ground station's own pauses on a loaded machine are wall time,
        and 1.5 vehicle s at ×4 would be 0.375 s of it (the vehicle's own offboard-loss
        failsafe still judges in vehicle time)."""
        return max(self.options.lost_timeout, MIN_LOST_WALL * self.speedup)

    def _watch(self, now: float) -> None:
        opts = self.options
        lost_after = self._lost_after()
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
                if now > lost_after and not self._link_alive(vid):
                    self._lose(vid, f"no status on the bus for {now:.1f} s")
                continue
            st = c.status
            age = c.age() * self.speedup
            # (a status from just before t = 0 has no mission time: its age says enough)
            sample_age = now - st.t_mission if st.t_mission is not None else 0.0
            hb = st.link.heartbeat_age_s
            if age > lost_after:
                if not self._link_alive(vid):
                    self._lose(vid, f"no status on the bus for {age:.1f} s")
                continue  # a stale status is no measurement: nothing else judged on it
            if self._contradicted(vid, st, now):
                continue
            if sample_age > lost_after:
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

    def _link_alive(self, vid: str) -> bool:
        """The flight's own MAVLink link still hears ``vid`` (within its loss timeout): a bus
        status gone stale is then our bus's hiccup (its publisher starved on a loaded machine,
        a router restarting), not a lost vehicle. Without the flight's link (the station of
        onboard agents) the bus is the only witness, and a stale status means lost."""
        silent, limit = self._link_silence(vid, None)  # None without the flight's link
        return silent is not None and silent <= limit

    def _link_silence(self, vid: str, heartbeat_age: float | None) -> tuple[float | None,
                                                                           float]:
        """(seconds since anything arrived from ``vid`` on the flight's own link, the loss
        timeout: max(``lost_timeout``, 2.5 of its heartbeat intervals, vehicles.link)).
        Without a link (a stand-in flight) the bus status's heartbeat age stands in for it."""
        limit = self._lost_after()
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
        elif (unsettled := self._unsettled(vid, t, dev)) is not None:
            reason = unsettled
        else:
            risk = self._forecast(vid, t)
            if risk is None:
                self._thaw_drag(vid, dev)
                return
            reason, extra = risk
        trigger = _Trigger(vid, dev, t, time.perf_counter(), reason, resume is not None, extra)
        self._freeze_drag(vid, f"being replanned: {reason}")
        with self._lock:
            if vid in self._busy:
                return
            self._busy.add(vid)
        try:
            self._pool.submit(self._single, trigger)
        except RuntimeError:  # shutting down
            with self._lock:
                self._busy.discard(vid)

    def _unsettled(self, vid: str, t: float, dev: float) -> str | None:
        """The trigger text when ``vid``'s last rejoin is due its settle check (once) and the
        drone is still more than ``settle_fraction`` η off its plan; else None."""
        due = self._settle_at.get(vid)
        if due is None or t < due:
            return None
        self._settle_at.pop(vid, None)
        limit = self.options.settle_fraction * self.threshold
        if dev <= limit:
            return None
        return (f"not settled: {dev:.2f} m off its plan {self.options.settle_check:.1f} s "
                f"after its rejoin (> {limit:.2f} m)")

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
        more than the vehicle flies."""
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

