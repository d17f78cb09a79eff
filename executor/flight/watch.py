"""The flight's watch on its vehicles (receiver thread): telemetry into the log and the drag
estimator, mode and arming changes, STATUSTEXT failsafe reports, ground-station actions, and
the release of a vehicle somebody else took (a pilot, a failsafe of its autopilot).

Who flies a vehicle is decided here: the executor's own hold or land is never "lost offboard
control" (:mod:`executor.flight.control`); a mode the executor did not command is a takeover.
A release that comes within 3 s of a "failsafe"/"fence" STATUSTEXT is its autopilot's
(``failsafed``): such a vehicle is recovered (landed by the executor) once its autopilot's own
action is over; a pilot's is never.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import TYPE_CHECKING, Any

import numpy as np

from vehicles.autopilots import CommandResult
from vehicles.drag import DragEstimator
from vehicles.gcs import GcsEvent
from vehicles.link import LinkEvent
from vehicles.state import VehicleState

if TYPE_CHECKING:
    from executor.flight.flight import Flight

log = logging.getLogger("executor.flight.flight")

FAILSAFE_WINDOW = 3.0  # s: a release this soon after a failsafe report is the autopilot's


class VehicleWatch:
    """Callbacks of every vehicle driver, and who flies which vehicle."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        # released vehicles the executor lands after all (left hovering in the autopilot's
        # hold mode by a failsafe, nobody flying them), and the ones a pilot took (never)
        self.recovered: set[str] = set()
        self.pilot: set[str] = set()
        self.failsafe_text: dict[str, float] = {}  # vehicle -> clock of its last failsafe
        self.failsafed: set[str] = set()  # released by an autopilot failsafe
        self.held: set[str] = set()  # the executor commanded their hold mode
        self.land_seen: set[str] = set()  # reported their land mode since it was commanded
        self._link_thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ---- telemetry ----------------------------------------------------------------------------
    def on_message(self, vid: str, msg: Any, t: float) -> None:
        f = self.f
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            state = f.drivers[vid].tracker.snapshot()
            if f.log is not None:
                f.log.state(vid, state, t)
            est = f.drag.get(vid)
            if est is not None and state.position is not None:
                self._drag_sample(vid, est, state.position, t)
            vb = f.velocity_bias.get(vid)
            if vb is not None:  # the vehicle's own NED and clock (vehicles.velocity_bias)
                vb.update(msg.time_boot_ms * 1e-3, msg.x, msg.y, msg.vx, msg.vy)
        elif kind == "ATTITUDE" and f.pace is not None:
            f.pace.sample(vid, msg.time_boot_ms * 1e-3)
        if f.log is not None:
            f.log.telemetry(vid, msg, t)
        if kind == "STATUSTEXT":
            self.on_statustext(vid, msg)

    def _drag_sample(self, vid: str, est: DragEstimator, p: np.ndarray, t: float) -> None:
        """Feed the drag estimator one position sample (receiver thread, ~10 µs): the
        mission reference p*, v* streamed for the sample's time t (streamer tick
        (t − c₀)/Ts, interpolated) against the flown p; only while the mission is flown
        under offboard control."""
        f = self.f
        s = f.streamer
        if s is None or s.mission_start is None:
            return
        seg = s.segments.get(vid)
        if seg is None or seg.phase != "mission" or not f.control.get(vid).offboard:
            return
        x = (t - s.clock_of(seg.start)) / f.ts
        n = len(seg.enu)
        if not (0.0 <= x <= n - 1):
            return
        i = min(int(x), n - 2) if n > 1 else 0
        frac = x - i
        row = seg.enu[i] if n == 1 else (1.0 - frac) * seg.enu[i] + frac * seg.enu[i + 1]
        est.update(t, row[0:3], row[3:6], p)

    def on_link_event(self, vid: str, ev: LinkEvent) -> None:
        """A link's spoofing / signing / pinning report (once per source, receiver thread):
        attacks are warning events, the rest info."""
        level = "warning" if ev.is_attack else "info"
        # the link names its vehicle itself: name it once
        text = ev.message if ev.message.startswith(f"{vid}: ") else f"{vid}: {ev.message}"
        self.f._event(f"link_{ev.kind}", text, level=level, vehicle=vid,
                      source=ev.source, link_event=ev.kind, sysid=ev.sysid)

    def on_gcs_event(self, ev: GcsEvent) -> None:
        """A ground control station's action (receiver thread). A command routed to a vehicle
        that takes it away from the executor (mode change, land, RTL, arm...) is a pilot
        takeover, as a mode change the executor did not command is from the RC."""
        f = self.f
        level = "warning" if ev.kind in ("refused", "ambiguous") or ev.takeover else "info"
        f._event(f"gcs_{ev.kind}", ev.text, level=level, vehicle=ev.vehicle_id,
                 gcs=ev.gcs, message=ev.message, command=ev.command, count=ev.count)
        vid = ev.vehicle_id
        if ev.takeover and vid in f.drivers and vid not in f.lost:
            self.pilot.add(vid)
            if f.control.get(vid).commanded:
                self.release(vid, f"pilot takeover from the GCS ({ev.message}"
                                  f"{'' if ev.command is None else f' {ev.command}'})",
                             kind="offboard_lost")

    def on_statustext(self, vid: str, msg: Any) -> None:
        f = self.f
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        text = text.rstrip("\x00")
        if msg.severity <= 4:
            f._event("statustext", f"{vid}: {text}", level="warning", vehicle=vid)
        low = text.lower()
        if "failsafe" in low or "fence" in low:  # PX4 "Failsafe activated", ArduPilot
            self.failsafe_text[vid] = f.clock.now()  # "Polygon fence breached"
        if f.control.get(vid).offboard:
            drv = f.drivers[vid]
            hint = drv.autopilot.mode_hint(text)
            if hint is not None and hint != drv.autopilot.offboard_mode:
                self.release(vid, f"left offboard control ({text!r})", kind="offboard_lost")

    def on_command(self, vid: str, result: CommandResult) -> None:
        f = self.f
        if f.log is not None:
            f.log.command(vid, result, f.clock.now())

    def on_change(self, vid: str, old: VehicleState, new: VehicleState) -> None:
        f = self.f
        if old.mode != new.mode or old.armed != new.armed:
            f._event("mode", f"{vid}: {new.mode}{' armed' if new.armed else ' disarmed'}",
                     vehicle=vid, mode=new.mode, armed=new.armed, previous=old.mode)
            if f.log is not None:  # the state topic shows every change, not only at 30 Hz
                f.log.state(vid, new, f.clock.now())
        if old.landed != new.landed:
            f._event("landed_state", f"{vid}: {new.landed.name}", vehicle=vid,
                     landed=new.landed.name)
        exp = f.control.get(vid)
        ap = f.drivers[vid].autopilot
        if exp.offboard:
            if old.offboard and not new.offboard:
                self.release(vid, f"left offboard control: now {new.mode}"
                                  f"{'' if new.armed else ' (disarmed)'}", kind="offboard_lost")
        elif exp.intent in ("hold", "land") and old.mode != new.mode and new.armed \
                and new.mode != "UNKNOWN":
            allowed = {ap.hold_mode, ap.land_mode, ap.rtl_mode} if exp.intent == "hold" \
                else {ap.land_mode, ap.rtl_mode}
            if exp.intent == "land" and vid in self.held and vid not in self.land_seen:
                # its own hold, commanded just before the LAND (a 2nd Ctrl-C), may show
                # first: the executor's command, not a takeover
                allowed.add(ap.hold_mode)
            if new.mode == ap.land_mode:
                self.land_seen.add(vid)
            if new.mode not in allowed:
                # somebody else (a pilot, a ground station) took the vehicle over
                self.release(vid, f"taken over while the executor commanded {exp.mode}: "
                                  f"now {new.mode}", kind="offboard_lost")

    # ---- who flies it ---------------------------------------------------------------------
    def release(self, vid: str, why: str, kind: str) -> None:
        """Stop controlling ``vid`` (pilot takeover, failsafe); the others continue."""
        f = self.f
        f.control.set(vid, "none", None, f.clock.now(), why)
        f.controlled.discard(vid)
        t_fs = self.failsafe_text.get(vid)
        if kind == "offboard_lost" and t_fs is not None and \
                f.clock.now() - t_fs < FAILSAFE_WINDOW:
            self.failsafed.add(vid)  # its autopilot, not a pilot, took it
        if vid in f.lost:
            if vid in self.recovered:  # taken over again while the executor landed it
                self.recovered.discard(vid)
                self.pilot.add(vid)
                f._event(kind, f"{vid}: {why}", level="error", vehicle=vid, reason=why)
            return
        f.lost[vid] = why
        if f.streamer is not None:
            f.streamer.set_segment(vid, None)
        f._event(kind, f"{vid}: {why}", level="error", vehicle=vid, reason=why)

    def ours(self, vid: str) -> bool:
        """The executor brings ``vid`` down: not released, or released and recovered."""
        return vid not in self.f.lost or vid in self.recovered

    # ---- link statistics --------------------------------------------------------------------
    def start_link_stats(self) -> None:
        self._link_thread = threading.Thread(target=self._link_stats, name="link-stats",
                                             daemon=True)
        self._link_thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        """Stop and join the link-statistics thread."""
        self._stop.set()
        t = self._link_thread
        if t is not None and t.is_alive() and t is not threading.current_thread():
            t.join(timeout=timeout)

    def _link_stats(self) -> None:
        """Once a second: each link's health, drag and velocity-bias estimates into the log;
        ``link_lost`` / ``link_ok`` when a vehicle goes silent or is heard again."""
        f = self.f
        last_warned: dict[str, bool] = {}
        while not self._stop.is_set():
            now = f.clock.now()
            for vid, drv in f.drivers.items():
                h = drv.link.health()
                if f.log is not None:
                    f.log.link(vid, h, now)
                    est = f.drag.get(vid)
                    if est is not None:
                        e = est.estimate()
                        f.log.write_json(
                            f"/vehicles/{vid}/drag", "stlfleet.DragEstimate",
                            {"t": now, "k": e.k, "lag": e.lag if math.isfinite(e.lag) else None,
                             "samples": e.samples})
                    vb = f.velocity_bias.get(vid)
                    if vb is not None:
                        b = vb.estimate()
                        f.log.write_json(
                            f"/vehicles/{vid}/velocity_bias", "stlfleet.VelocityBias",
                            {"t": now, "north": b.north, "east": b.east, "span": b.span,
                             "resets": b.resets})
                # lost: nothing at all (any message) for longer than the loss timeout the
                # vehicle's own heartbeat rate sets (vehicles.link: 2.5 intervals, >= 1.5 s)
                bad = h.vehicle_lost
                if bad != last_warned.get(vid, False):
                    last_warned[vid] = bad
                    f._event("link_lost" if bad else "link_ok",
                             f"{vid}: link {'lost' if bad else 'back'} ({h.describe()})",
                             level="error" if bad else "info", vehicle=vid)
            try:
                f.safeguards.keep_ceilings()
            except Exception:  # noqa: BLE001 - the link statistics must go on
                log.exception("keeping the fence ceilings failed")
            self._stop.wait(1.0 / f.clock.speedup)
