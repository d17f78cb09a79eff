"""The commander of a mock vehicle: its mode/arming state machine and the MAVLink commands
(COMMAND_LONG / COMMAND_INT) that drive it, as PX4's commander and ArduPilot's GCS_MAVLINK
handle them; flavours override the ``cmd_*`` methods where they differ.
"""

from __future__ import annotations

import logging
import math

log = logging.getLogger("sitl_mock.autopilot")

FORCE_MAGIC = 21196  # param2 of COMPONENT_ARM_DISARM to force (PX4 and ArduPilot)


class CommanderMixin:
    """Modes, arming and commands (part of :class:`sitl_mock.core.Autopilot`)."""

    # ================================================================== state changes
    def _become_ready(self) -> None:
        self.ready = True
        log.info("sys %d position estimate ready at %.2f", self.cfg.sysid, self.sim_time)
        self.on_ready()
        self.capture_hold()

    def on_ready(self) -> None:
        return None

    def set_mode(self, mode: str, reason: str = "", capture: bool = True) -> None:
        if mode == self.mode and mode not in ("RTL", "LAND"):
            return
        old = self.mode
        self.mode = mode
        if capture:
            self.capture_hold()
        if mode == "RTL":
            self.rtl_stage = "descend" if self.landed else "climb"
        if mode in ("OFFBOARD", "GUIDED") and reason == "":
            self.failsafe = None
        self.on_mode_change(old, mode, reason)
        log.info("sys %d mode %s -> %s %s", self.cfg.sysid, old, mode, reason)

    def on_mode_change(self, old: str, new: str, reason: str) -> None:
        return None

    def arm(self) -> None:
        self.armed = True
        self.armed_at = self.sim_time
        if self.ever_armed_at is None:
            self.ever_armed_at = self.sim_time
        self.flew_since_arming = False
        self.landed_since = self.sim_time
        self._gcs_loss_done = False
        self.failsafe = None
        self.capture_hold()
        self.on_arm()
        log.info("sys %d armed at %.2f", self.cfg.sysid, self.sim_time)

    def on_arm(self) -> None:
        return None

    def disarm(self, reason: str) -> None:
        self.armed = False
        self.statustext(6, f"Disarmed ({reason})")
        log.info("sys %d disarmed at %.2f: %s", self.cfg.sysid, self.sim_time, reason)
        self.on_disarm_hook(reason)

    # ------------------------------------------------------------------ commands
    def _command(self, msg, command: int, p: tuple, frame: int | None) -> None:
        d = self.dialect
        handlers = {
            d.MAV_CMD_COMPONENT_ARM_DISARM: self.cmd_arm,
            d.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            d.MAV_CMD_NAV_TAKEOFF: self.cmd_takeoff,
            d.MAV_CMD_NAV_LAND: self.cmd_land,
            d.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.cmd_rtl,
            d.MAV_CMD_SET_MESSAGE_INTERVAL: self.cmd_set_interval,
            d.MAV_CMD_GET_MESSAGE_INTERVAL: self.cmd_get_interval,
            d.MAV_CMD_REQUEST_MESSAGE: self.cmd_request_message,
            d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.cmd_capabilities,
            d.MAV_CMD_GET_HOME_POSITION: self.cmd_get_home,
            d.MAV_CMD_DO_REPOSITION: self.cmd_reposition,
            d.MAV_CMD_DO_CHANGE_SPEED: self.cmd_change_speed,
        }
        handlers.update(self.extra_commands())
        handler = handlers.get(command)
        if handler is None:
            self.ack(msg, command, d.MAV_RESULT_UNSUPPORTED)
            return
        result, after = handler(p, frame)
        self.ack(msg, command, result)
        if after is not None:
            after()

    def reposition_target(self, p: tuple, frame: int | None) -> tuple[float, float, float]:
        """Local NED target of MAV_CMD_DO_REPOSITION (params 5–7: lat, lon, alt; a NaN keeps the
        current estimate's value; COMMAND_INT carries degE7 and its frame says whether the
        altitude is relative to home or AMSL)."""
        d = self.dialect
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:
            lat, lon = lat * 1e-7, lon * 1e-7
        e = self.est
        x, y = (e.x, e.y) if not (math.isfinite(lat) and math.isfinite(lon)) \
            else self.proj.project(lat, lon)
        if math.isfinite(alt):
            rel = frame in (d.MAV_FRAME_GLOBAL_RELATIVE_ALT, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            z = -alt if rel else self.proj.alt0_m - alt
        else:
            z = e.z
        return x, y, z

    def reject(self) -> int:
        """A refusal for a state that may pass: PX4 TEMPORARILY_REJECTED, ArduPilot FAILED."""
        d = self.dialect
        return d.MAV_RESULT_TEMPORARILY_REJECTED if self.flavour == "px4" \
            else d.MAV_RESULT_FAILED

    def arm_text(self, reason: str) -> str:
        return reason

    def cmd_arm(self, p: tuple, frame):
        d = self.dialect
        force = abs(p[1] - FORCE_MAGIC) < 0.5
        if p[0] > 0.5:
            if self.armed:
                return d.MAV_RESULT_ACCEPTED, None
            reason = self.arm_refusal()
            if reason is not None and not force:
                self.statustext(3, self.arm_text(reason))
                return self.reject(), None
            return d.MAV_RESULT_ACCEPTED, self.arm
        if not self.armed:
            return d.MAV_RESULT_ACCEPTED, None
        if not self.landed and not force:
            self.statustext(3, "Disarming denied: not landed")
            return self.reject(), None
        return d.MAV_RESULT_ACCEPTED, lambda: self.disarm("external command")

    def _cmd_set_mode(self, p: tuple, frame):
        d = self.dialect
        if not int(p[0]) & d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return d.MAV_RESULT_DENIED, None
        result, _command = self.request_mode(p, None)
        return result, None

    def cmd_land(self, p: tuple, frame):
        return self.dialect.MAV_RESULT_ACCEPTED, lambda: self.set_mode("LAND")

    def cmd_rtl(self, p: tuple, frame):
        if not self.ready:
            return self.reject(), None
        return self.dialect.MAV_RESULT_ACCEPTED, lambda: self.set_mode("RTL")

    def cmd_reposition(self, p: tuple, frame):
        return self.dialect.MAV_RESULT_UNSUPPORTED, None

    def cmd_change_speed(self, p: tuple, frame):
        return self.dialect.MAV_RESULT_UNSUPPORTED, None

    def interval_refusal(self, name: str | None, msg_id: int) -> int | None:
        """A MAV_RESULT refusing SET_MESSAGE_INTERVAL for this message, or None."""
        if name is None:
            log.info("sys %d cannot stream message id %d", self.cfg.sysid, msg_id)
            return self.dialect.MAV_RESULT_UNSUPPORTED
        return None

    def cmd_set_interval(self, p: tuple, frame):
        d = self.dialect
        msg_id = int(p[0])
        name = self._names_by_id.get(msg_id)
        refusal = self.interval_refusal(name, msg_id)
        if refusal is not None:
            return refusal, None
        assert name is not None
        interval_us = p[1]
        if interval_us < 0:
            interval = 0.0
        elif interval_us == 0:
            hz = self.rates.get(name) or 1.0
            interval = 1.0 / hz
        else:
            interval = interval_us * 1e-6
        self.set_interval(name, interval)
        return d.MAV_RESULT_ACCEPTED, None

    def set_interval(self, name: str, interval: float) -> None:
        st = self.streams[name]
        st[0] = interval
        st[1] = self.sim_time
        self._next_tel_due = self.sim_time

    def cmd_get_interval(self, p: tuple, frame):
        d = self.dialect
        name = self._names_by_id.get(int(p[0]))
        if name is None:
            return d.MAV_RESULT_UNSUPPORTED, None
        interval = self.streams[name][0]
        us = int(interval * 1e6) if interval > 0 else -1

        def reply() -> None:
            self.send(self.mav.message_interval_encode(int(p[0]), us))

        return d.MAV_RESULT_ACCEPTED, reply

    def cmd_request_message(self, p: tuple, frame):
        d = self.dialect
        msg_id = int(p[0])
        if msg_id == d.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return d.MAV_RESULT_ACCEPTED, self.send_autopilot_version
        name = self._names_by_id.get(msg_id)
        if name is None:
            return d.MAV_RESULT_UNSUPPORTED, None
        if name in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN", "LOCAL_POSITION_NED",
                    "GLOBAL_POSITION_INT") and not self.ready:
            return d.MAV_RESULT_FAILED, None
        return d.MAV_RESULT_ACCEPTED, lambda: self.send_named(name)

    def cmd_capabilities(self, p: tuple, frame):
        return self.dialect.MAV_RESULT_ACCEPTED, self.send_autopilot_version

    def cmd_get_home(self, p: tuple, frame):
        d = self.dialect
        if not self.ready:
            return d.MAV_RESULT_FAILED, None
        return d.MAV_RESULT_ACCEPTED, lambda: self.send_named("HOME_POSITION")

