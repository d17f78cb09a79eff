"""Incoming MAVLink of a mock vehicle: the signing check, dispatch, GCS heartbeats, SETUP_SIGNING,
offboard setpoints (SET_POSITION_TARGET_*), the parameter protocol and the mission/fence
protocol (:class:`sitl_mock.fence.MissionProtocol`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any, ClassVar

from sitl_mock.controller import NAN, Setpoint
from sitl_mock.fence import MissionItem
from sitl_mock.params import ParamError
from sitl_mock.physics import wrap_pi

log = logging.getLogger("sitl_mock.autopilot")


class MessageMixin:
    """Receives messages (part of :class:`sitl_mock.core.Autopilot`)."""

    _HANDLERS: ClassVar[dict[str, Callable]] = {}

    # ================================================================== incoming
    def handle(self, msg: Any) -> bool:
        """React to one decoded MAVLink message; False if it was refused (signing)."""
        if not self.accept(msg):
            return False
        self.dispatch(msg)
        return True

    def accept(self, msg: Any) -> bool:
        """The signing check (and crash): whether the message may be acted on."""
        if self.crashed or msg.get_type() == "BAD_DATA":
            return False
        if self.signing.active:
            reason = self.signing.check(self.mav, msg.get_msgbuf(), msg.get_msgId(),
                                        (msg.get_srcSystem(), msg.get_srcComponent()))
            if reason is not None:
                self.refused[reason] = self.refused.get(reason, 0) + 1
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                if self.signing.warn_once(src, reason):
                    log.warning("sys %d refused %s from %d/%d: %s (counting further ones)",
                                self.cfg.sysid, msg.get_type(), src[0], src[1], reason)
                return False
        return True

    def dispatch(self, msg: Any) -> None:
        """Act on an accepted message."""
        handler = self._HANDLERS.get(msg.get_type())
        if handler is not None:
            handler(self, msg)

    def for_me(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.cfg.sysid):
            return False
        return target_component is None or target_component in (0, self.cfg.compid)

    def _on_heartbeat(self, msg) -> None:
        if msg.type == self.dialect.MAV_TYPE_GCS and msg.get_srcSystem() != self.cfg.sysid \
                and self.accepts_gcs_heartbeat(msg.get_srcSystem()):
            self.gcs_last_heartbeat = self.sim_time

    def accepts_gcs_heartbeat(self, sysid: int) -> bool:
        """Whether a GCS heartbeat from ``sysid`` feeds the GCS-loss failsafe (PX4: any)."""
        return True

    def _on_command_long(self, msg) -> None:
        if not self.for_me(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        self._command(msg, msg.command, params, None)

    def _on_command_int(self, msg) -> None:
        if not self.for_me(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                  msg.z)
        self._command(msg, msg.command, params, msg.frame)

    def _on_set_mode(self, msg) -> None:
        if msg.target_system != self.cfg.sysid:
            return
        result, command = self.request_mode((), msg.custom_mode)
        self.ack(msg, command, result)

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:
            self.send(self.mav.timesync_encode(int(self.sim_time * 1e9), msg.ts1))

    def _on_setup_signing(self, msg) -> None:
        if not self.for_me(msg.target_system, msg.target_component):
            return
        refusal = self.setup_signing_refusal()
        if refusal is not None:
            log.warning("sys %d SETUP_SIGNING refused: %s", self.cfg.sysid, refusal)
            return
        self.signing.setup(bytes(msg.secret_key), int(msg.initial_timestamp))
        self._apply_signing()
        log.warning("sys %d signing %s by SETUP_SIGNING from %d/%d", self.cfg.sysid,
                    "enabled" if self.signing.active else "disabled", msg.get_srcSystem(),
                    msg.get_srcComponent())

    def setup_signing_refusal(self) -> str | None:
        return None

    def _apply_signing(self) -> None:
        sg = self.mav.signing
        sg.stream_timestamps.clear()
        if self.signing.active:
            sg.secret_key = self.signing.secret
            sg.link_id = self.signing.link_id
            sg.timestamp = max(sg.timestamp, self.signing.timestamp)
            sg.sign_outgoing = True
        else:
            sg.secret_key = None
            sg.sign_outgoing = False

    def housekeeping(self, wall_now: float) -> None:
        """Periodic work in wall time (the runner calls it a few times a second)."""
        if self.signing.active:
            self.signing.timestamp = max(self.signing.timestamp, self.mav.signing.timestamp)
            self.signing.maybe_save(wall_now)

    def close(self) -> None:
        if self.signing.active:
            self.signing.timestamp = max(self.signing.timestamp, self.mav.signing.timestamp)
            self.signing.save()

    # ------------------------------------------------------------------ setpoints
    def _on_set_position_target_local_ned(self, msg) -> None:
        # PX4 and ArduPilot take setpoints addressed to their own system id only
        if msg.target_system != self.cfg.sysid or msg.target_component not in (0, 1):
            return
        ok = msg.coordinate_frame == self.dialect.MAV_FRAME_LOCAL_NED
        m = msg.type_mask
        sp = None
        if ok:
            sp = self.setpoint_from(m, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz,
                                    msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
            ok = sp is not None
        self._accept_setpoint(msg, sp, m, ok)

    def _on_set_position_target_global_int(self, msg) -> None:
        if msg.target_system != self.cfg.sysid or msg.target_component not in (0, 1):
            return
        d = self.dialect
        frame = msg.coordinate_frame
        ok = frame in (d.MAV_FRAME_GLOBAL, d.MAV_FRAME_GLOBAL_INT,
                       d.MAV_FRAME_GLOBAL_RELATIVE_ALT, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        m = msg.type_mask
        sp = None
        if ok:
            x, y = self.proj.project(msg.lat_int * 1e-7, msg.lon_int * 1e-7)
            if frame in (d.MAV_FRAME_GLOBAL, d.MAV_FRAME_GLOBAL_INT):
                z = self.proj.alt0_m - msg.alt
            else:
                z = -msg.alt
            if m & 3:
                m |= 3  # latitude and longitude go together
            sp = self.setpoint_from(m, x, y, z, msg.vx, msg.vy, msg.vz, msg.afx,
                                    msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
            ok = sp is not None
        self._accept_setpoint(msg, sp, m, ok)

    @staticmethod
    def setpoint_from(m: int, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate):
        """type_mask bits: 1,2,4 position; 8,16,32 velocity; 64,128,256 acceleration;
        512 force; 1024 yaw; 2048 yaw rate (1 = ignore)."""
        sp = Setpoint(
            x=NAN if m & 1 else x, y=NAN if m & 2 else y, z=NAN if m & 4 else z,
            vx=NAN if m & 8 else vx, vy=NAN if m & 16 else vy, vz=NAN if m & 32 else vz,
            afx=NAN if m & 64 else afx, afy=NAN if m & 128 else afy,
            afz=NAN if m & 256 else afz,
            yaw=NAN if m & 1024 else yaw, yaw_rate=NAN if m & 2048 else yaw_rate,
        )
        vals = (sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz, sp.afx, sp.afy, sp.afz)
        if all(v != v for v in vals):
            return None  # nothing to track
        if any(v == v and not math.isfinite(v) for v in vals + (sp.yaw, sp.yaw_rate)):
            return None
        if sp.yaw == sp.yaw:
            sp.yaw = wrap_pi(sp.yaw)
        return sp

    def _accept_setpoint(self, msg, sp: Setpoint | None, type_mask: int, ok: bool) -> None:
        t = self.sim_time
        if ok and not self.accept_setpoint_mode():
            ok = False
        if ok and sp is not None:
            ok = self.setpoint_allowed(sp)
        if self.setpoint_hook is not None:
            self.setpoint_hook(msg.get_msgId(), ok)
        if not ok or sp is None:
            return
        if t - self.sp_last > 0.5:
            self.sp_stream_start = t
        self.sp_last = t
        self.ext_sp_type_mask = type_mask
        self.take_setpoint(sp)

    def setpoint_allowed(self, sp: Setpoint) -> bool:
        return True

    def take_setpoint(self, sp: Setpoint) -> None:
        self.ext_sp = sp

    def offboard_stream_ok(self) -> bool:
        """Setpoints above 2 Hz (no gap > 0.5 s) for at least 1 s, the last one fresh."""
        t = self.sim_time
        return t - self.sp_last <= 0.5 and self.sp_last - self.sp_stream_start >= 1.0 - 1e-9

    # ------------------------------------------------------------------ parameters
    def _on_param_request_read(self, msg) -> None:
        if not self.for_me(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            if msg.param_index < len(self.params.names):
                self.send_param(self.params.names[msg.param_index])
            return
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if name in self.params:
            self.send_param(name)

    def _on_param_request_list(self, msg) -> None:
        if not self.for_me(msg.target_system, msg.target_component):
            return
        for name in self.params.names:
            self.send_param(name)

    def _on_param_set(self, msg) -> None:
        if not self.for_me(msg.target_system, msg.target_component):
            return
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if name not in self.params:
            log.info("sys %d PARAM_SET of unknown %r ignored", self.cfg.sysid, name)
            return
        value = self.params.decode(name, msg.param_value)
        try:
            self.params.set(name, value)
        except ParamError as exc:
            log.info("sys %d PARAM_SET refused: %s", self.cfg.sysid, exc)
            self.statustext(4, f"Param {name}: invalid value")
        self.send_param(name)

    def _on_param_change(self, name: str, value: float) -> None:
        self.apply_params()

    def _apply_params_all(self) -> None:
        self.apply_params()

    def send_param(self, name: str) -> None:
        wire, ptype = self.params.encode(name)
        self.send(self.mav.param_value_encode(
            name.encode(), wire, ptype, len(self.params.names), self.params.index(name)))

    # ------------------------------------------------------------------ mission protocol
    def _mission_src(self, msg) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _mission_type(self, msg) -> int:
        return int(getattr(msg, "mission_type", 0) or 0)

    def _on_mission_count(self, msg) -> None:
        if self.for_me(msg.target_system, msg.target_component):
            self.mission.handle_count(self._mission_src(msg), msg.count, self._mission_type(msg),
                                      self.sim_time)

    def _on_mission_item_int(self, msg) -> None:
        if self.for_me(msg.target_system, msg.target_component):
            self.mission.handle_item(self._mission_src(msg), MissionItem(
                msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                msg.param2, msg.param3, msg.param4, int(msg.x), int(msg.y), msg.z,
                self._mission_type(msg)), self.sim_time)

    def _on_mission_item(self, msg) -> None:
        if self.for_me(msg.target_system, msg.target_component):
            self.mission.handle_item(self._mission_src(msg), MissionItem(
                msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                msg.param2, msg.param3, msg.param4, int(round(msg.x * 1e7)),
                int(round(msg.y * 1e7)), msg.z, self._mission_type(msg)), self.sim_time)

    def _on_mission_request_list(self, msg) -> None:
        if self.for_me(msg.target_system, msg.target_component):
            self.mission.handle_request_list(self._mission_src(msg), self._mission_type(msg),
                                             self.sim_time)

    def _on_mission_request_int(self, msg) -> None:
        if self.for_me(msg.target_system, msg.target_component):
            self.mission.handle_request(self._mission_src(msg), msg.seq,
                                        self._mission_type(msg), True, self.sim_time)

    def _on_mission_request(self, msg) -> None:
        if self.for_me(msg.target_system, msg.target_component):
            self.mission.handle_request(self._mission_src(msg), msg.seq,
                                        self._mission_type(msg), False, self.sim_time)

    def _on_mission_clear_all(self, msg) -> None:
        if self.for_me(msg.target_system, msg.target_component):
            self.mission.handle_clear_all(self._mission_src(msg), self._mission_type(msg))

    def _on_mission_ack(self, msg) -> None:
        if self.for_me(msg.target_system, msg.target_component):  # the end of a download
            self.mission.handle_ack(self._mission_src(msg), self._mission_type(msg))

    def _mission_send(self, kind: str, **kw) -> None:
        m = self.mav
        if kind == "text":
            self.statustext(kw["severity"], kw["text"])
            return
        ts, tc = kw["target"]
        if kind == "ack":
            self.send(m.mission_ack_encode(ts, tc, kw["result"], kw["mission_type"]))
        elif kind == "count":
            self.send(m.mission_count_encode(ts, tc, kw["count"], kw["mission_type"]))
        elif kind == "request_int":
            self.send(m.mission_request_int_encode(ts, tc, kw["seq"], kw["mission_type"]))
        elif kind == "item_int":
            it: MissionItem = kw["item"]
            self.send(m.mission_item_int_encode(
                ts, tc, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1,
                it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type))
        elif kind == "item":
            it = kw["item"]
            self.send(m.mission_item_encode(
                ts, tc, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1,
                it.param2, it.param3, it.param4, it.x * 1e-7, it.y * 1e-7, it.z,
                it.mission_type))
