"""The vehicle driver: one link, one autopilot flavour, one state tracker, per vehicle.

It connects (first heartbeat, system id), asks for telemetry at the rates the flight needs
(``SET_MESSAGE_INTERVAL``) and for the local origin (``REQUEST_MESSAGE`` GPS_GLOBAL_ORIGIN and
HOME_POSITION), and wraps the flavour's commands. Setpoints go out as
``SET_POSITION_TARGET_LOCAL_NED`` in ``MAV_FRAME_LOCAL_NED`` with position, velocity,
acceleration feed-forward and yaw (yaw rate ignored): :meth:`VehicleDriver.encode_setpoint`
packs one into bytes so the streamer only does a non-blocking ``sendto`` per vehicle and tick.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from vehicles.autopilots import Autopilot, Commander, CommandResult, autopilot_for
from vehicles.frames import LocalFrame
from vehicles.link import LinkError, LinkHub, MavLink, mavlink
from vehicles.state import StateTracker, VehicleState

log = logging.getLogger(__name__)

# ignore yaw rate only: position + velocity + acceleration feed-forward + yaw
TYPE_MASK_PVA_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
MSG = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (
    "HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS",
    "BATTERY_STATUS", "EXTENDED_SYS_STATE", "ESTIMATOR_STATUS", "GPS_GLOBAL_ORIGIN",
    "HOME_POSITION", "POSITION_TARGET_LOCAL_NED", "GPS_RAW_INT", "VFR_HUD")}


def telemetry_rates(ts: float) -> dict[int, float]:
    """Message rates (Hz, vehicle time; 0 = off) for a flight at setpoint period ``ts``:
    position and heartbeat (mode changes are noticed within one period) at 1/Ts, the rest
    slower, and what the flight does not use off (30 vehicles share one ground station)."""
    fast = 1.0 / ts
    return {MSG["HEARTBEAT"]: fast, MSG["LOCAL_POSITION_NED"]: fast, MSG["ATTITUDE"]: fast / 2,
            MSG["EXTENDED_SYS_STATE"]: 5.0, MSG["GLOBAL_POSITION_INT"]: 5.0,
            MSG["SYS_STATUS"]: 2.0, MSG["BATTERY_STATUS"]: 1.0, MSG["HOME_POSITION"]: 0.5,
            MSG["ESTIMATOR_STATUS"]: 2.0, MSG["POSITION_TARGET_LOCAL_NED"]: 2.0,
            MSG["GPS_RAW_INT"]: 1.0, MSG["VFR_HUD"]: 0.0}


class VehicleDriver:
    """A vehicle seen from the ground station."""

    def __init__(self, vehicle_id: str, url: str, autopilot: str | Autopilot,
                 mission_origin: Any, *, sysid: int | None = None, clock: Any = None,
                 on_message: Callable[[str, Any, float], None] | None = None,
                 on_command: Callable[[str, CommandResult], None] | None = None,
                 on_change: Callable[[str, VehicleState, VehicleState], None] | None = None,
                 hub: LinkHub | None = None) -> None:
        self.vehicle_id = vehicle_id
        self.autopilot = autopilot_for(autopilot) if isinstance(autopilot, str) else autopilot
        self.link = MavLink(url, sysid=sysid, dialect=self.autopilot.dialect, clock=clock,
                            name=vehicle_id, hub=hub)
        self.clock = self.link.clock
        self.tracker = StateTracker(
            vehicle_id, mission_origin, self.autopilot.decode_mode,
            on_change=(lambda old, new: on_change(vehicle_id, old, new)) if on_change else None)
        self.commander = Commander(
            self.link, vehicle_id,
            on_result=(lambda r: on_command(vehicle_id, r)) if on_command else None)
        self.link.add_listener(self.tracker)
        if on_message is not None:
            self.link.add_listener(lambda msg, t: on_message(vehicle_id, msg, t))
        self._boot = time.monotonic()

    # ---- connection ----------------------------------------------------------------------
    def open(self) -> None:
        self.link.open()

    def connect(self, timeout: float, ts: float = 0.05) -> None:
        """Wait for the heartbeat, request telemetry and the origin (link-clock seconds)."""
        if self.link.mav is None:
            self.open()
        if not self.link.wait_heartbeat(timeout):
            raise LinkError(f"{self.vehicle_id}: no heartbeat on {self.link.url} within "
                            f"{timeout:.0f} s")
        refused = self.autopilot.request_telemetry(self.commander, telemetry_rates(ts))
        for text in refused:
            log.info("%s: telemetry request refused: %s", self.vehicle_id, text)
        self.request_origin()

    def request_origin(self) -> None:
        for name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
            self.autopilot.request_message(self.commander, MSG[name])

    def wait_origin(self, timeout: float) -> bool:
        """Wait until the local origin is known (re-requesting it every second)."""
        deadline = self.clock.now() + timeout
        next_request = self.clock.now() + 1.0
        while self.clock.now() < deadline:
            if self.tracker.frame is not None:
                return True
            if self.clock.now() >= next_request:
                self.request_origin()
                next_request = self.clock.now() + 1.0
            time.sleep(0.02 / self.clock.speedup)
        return self.tracker.frame is not None

    def close(self) -> None:
        self.link.close()

    # ---- state ---------------------------------------------------------------------------
    def state(self) -> VehicleState:
        self.tracker.set_link(self.link.health())
        return self.tracker.snapshot()

    @property
    def frame(self) -> LocalFrame | None:
        return self.tracker.frame

    # ---- setpoints -----------------------------------------------------------------------
    def encode_setpoint(self, time_boot_ms: int, ned: np.ndarray) -> bytes:
        """Pack one setpoint; ``ned`` = [x, y, z, vx, vy, vz, ax, ay, az, yaw] (local NED)."""
        link = self.link
        msg = link.mav.set_position_target_local_ned_encode(
            time_boot_ms & 0xFFFFFFFF, link.target_system or 1, link.target_component,
            mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_PVA_YAW, *(float(x) for x in ned), 0.0)
        with link._send_lock:
            buf = msg.pack(link.mav)
            link.mav.seq = (link.mav.seq + 1) % 256
        return buf

    def send_bytes(self, buf: bytes) -> bool:
        return self.link.send_bytes(buf)

    # ---- commands (raise CommandError on refusal) ----------------------------------------
    def set_mode(self, mode: str) -> CommandResult:
        return self.autopilot.set_mode(self.commander, mode)

    def arm(self) -> CommandResult:
        return self.autopilot.arm(self.commander)

    def disarm(self, force: bool = False) -> CommandResult:
        return self.autopilot.disarm(self.commander, force)

    def hold(self) -> CommandResult:
        return self.autopilot.hold(self.commander)

    def land(self) -> CommandResult:
        return self.autopilot.land(self.commander)

    def rtl(self) -> CommandResult:
        return self.autopilot.rtl(self.commander)

    def takeoff(self, altitude_above_home: float) -> None:
        s = self.state()
        amsl = s.home.alt if s.home is not None else (s.origin.alt if s.origin else 0.0)
        self.autopilot.takeoff(self.commander, altitude_above_home, amsl)

    def enter_offboard(self, stream_age: Callable[[], float]) -> CommandResult:
        return self.autopilot.enter_offboard(
            self.commander, stream_age, lambda s: time.sleep(s / self.clock.speedup))
