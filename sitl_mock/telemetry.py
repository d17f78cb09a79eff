"""Outgoing MAVLink of a mock vehicle: packing and counting, the telemetry streams at their
intervals, and every streamed message (HEARTBEAT, positions, attitude, SYS_STATUS, battery...).
"""

from __future__ import annotations

import logging
import math

log = logging.getLogger("sitl_mock.autopilot")


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class TelemetryMixin:
    """Sends messages (part of :class:`sitl_mock.core.Autopilot`)."""

    # ================================================================== outgoing
    def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        mid = msg.get_msgId()
        self.sent_counts[mid] = self.sent_counts.get(mid, 0) + 1
        self.transmit(buf)

    def ack(self, msg, command: int, result: int) -> None:
        self.send(self.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def statustext(self, severity: int, text: str) -> None:
        if self.crashed:
            return
        self.send(self.mav.statustext_encode(severity, text[:50].encode()))

    def capabilities(self) -> int:
        d = self.dialect
        return (d.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | d.MAV_PROTOCOL_CAPABILITY_MISSION_INT | d.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)

    def version(self) -> int:
        return 0

    def send_autopilot_version(self) -> None:
        self.send(self.mav.autopilot_version_encode(
            self.capabilities(), self.version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x5E7_0000 + self.cfg.sysid))

    def _telemetry(self, t: float) -> None:
        nxt = math.inf
        for name, st in self.streams.items():
            interval = st[0]
            if interval <= 0.0:
                continue
            if t >= st[1]:
                self.send_named(name)
                st[1] += interval
                if st[1] <= t:
                    st[1] = t + interval
            if st[1] < nxt:
                nxt = st[1]
        self._next_tel_due = nxt

    def base_mode(self) -> int:
        d = self.dialect
        base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode not in ("MANUAL", "STABILIZE", "ACRO"):
            base |= d.MAV_MODE_FLAG_STABILIZE_ENABLED | d.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= d.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def system_status(self) -> int:
        d = self.dialect
        if self.failsafe is not None and self.armed:
            return d.MAV_STATE_CRITICAL
        if self.armed:
            return d.MAV_STATE_ACTIVE
        return d.MAV_STATE_STANDBY

    def send_heartbeat(self) -> None:
        d = self.dialect
        ap = d.MAV_AUTOPILOT_PX4 if self.flavour == "px4" else d.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.send(self.mav.heartbeat_encode(d.MAV_TYPE_QUADROTOR, ap, self.base_mode(),
                                            self.heartbeat_custom_mode(), self.system_status()))

    def send_named(self, name: str) -> None:
        m = self.mav
        s = self.quad.state
        e = self.est
        tb = int(self.sim_time * 1000.0) & 0xFFFFFFFF
        tus = int(self.sim_time * 1e6)
        p = self.proj
        if name == "LOCAL_POSITION_NED":
            if self.ready:
                self.send(m.local_position_ned_encode(tb, e.x, e.y, e.z, e.vx, e.vy, e.vz))
        elif name == "ATTITUDE":
            self.send(m.attitude_encode(tb, s.roll, s.pitch, e.yaw, s.roll_rate,
                                        s.pitch_rate, s.yaw_rate))
        elif name == "ATTITUDE_QUATERNION":
            q = _euler_to_quat(s.roll, s.pitch, e.yaw)
            self.send(m.attitude_quaternion_encode(tb, *q, s.roll_rate, s.pitch_rate,
                                                   s.yaw_rate))
        elif name == "GLOBAL_POSITION_INT":
            if self.ready:
                lat, lon, alt = p.reproject(e.x, e.y, e.z)
                hdg = int(math.degrees(s.yaw) % 360.0 * 100.0) % 36000
                self.send(m.global_position_int_encode(
                    tb, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                    int(round((-e.z - self.home_up) * 1000)), _i16(e.vx * 100), _i16(e.vy * 100),
                    _i16(e.vz * 100), hdg))
        elif name == "GPS_RAW_INT":
            if self.ready:
                lat, lon, alt = p.reproject(s.x, s.y, s.z)
                vel = math.hypot(s.vx, s.vy)
                cog = int(math.degrees(math.atan2(s.vy, s.vx)) % 360.0 * 100.0) % 36000
                self.send(m.gps_raw_int_encode(
                    tus, 3, int(round(lat * 1e7)), int(round(lon * 1e7)),
                    int(round(alt * 1000)), 80, 120, int(vel * 100), cog, 14,
                    int(round(alt * 1000)), 500, 800, 200, 0, 0))
            else:
                self.send(m.gps_raw_int_encode(tus, 1, 0, 0, 0, 9999, 9999, 0, 0, 3))
        elif name == "HOME_POSITION":
            if self.ready:
                lat0, lon0, alt0 = self.cfg.home
                up = self.home_up  # local NED z of home: −up
                self.send(m.home_position_encode(
                    int(round(lat0 * 1e7)), int(round(lon0 * 1e7)),
                    int(round((alt0 + up) * 1000)), 0.0, 0.0, -up, [1.0, 0.0, 0.0, 0.0],
                    0.0, 0.0, 0.0, tus))
        elif name == "GPS_GLOBAL_ORIGIN":
            if self.ready:
                lat0, lon0, alt0 = self.cfg.home
                self.send(m.gps_global_origin_encode(
                    int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(round(alt0 * 1000)),
                    tus))
        elif name == "SYS_STATUS":
            self._send_sys_status()
        elif name == "BATTERY_STATUS":
            self._send_battery_status()
        elif name == "EXTENDED_SYS_STATE":
            self.send(m.extended_sys_state_encode(0, self.landed_state()))
        elif name == "POSITION_TARGET_LOCAL_NED":
            self._send_position_target(tb)
        elif name == "VFR_HUD":
            self.send(m.vfr_hud_encode(
                math.hypot(s.vx, s.vy), math.hypot(s.vx, s.vy),
                int(math.degrees(s.yaw) % 360.0), int(s.thrust * 100), self.cfg.home[2] - e.z,
                -e.vz))
        elif name == "ALTITUDE":
            amsl = self.cfg.home[2] - e.z
            self.send(m.altitude_encode(tus, amsl, amsl, -e.z, -e.z, -e.z, float("nan")))
        elif name == "SYSTEM_TIME":
            self.send(m.system_time_encode(0, tb))
        elif name == "HEARTBEAT":
            self.send_heartbeat()
        else:
            self.send_flavour_message(name, tb, tus)

    def send_flavour_message(self, name: str, tb: int, tus: int) -> None:
        return None

    def _send_position_target(self, tb: int) -> None:
        sp = self.active_sp
        if sp is None or not self.ready:
            return
        mask = 0
        vals = []
        for i, v in enumerate((sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz, sp.afx, sp.afy,
                               sp.afz)):
            if v != v:
                mask |= 1 << i
                vals.append(0.0)
            else:
                vals.append(v)
        yaw = sp.yaw if sp.yaw == sp.yaw else 0.0
        if sp.yaw != sp.yaw:
            mask |= 1024
        yr = sp.yaw_rate if sp.yaw_rate == sp.yaw_rate else 0.0
        if sp.yaw_rate != sp.yaw_rate:
            mask |= 2048
        self.send(self.mav.position_target_local_ned_encode(
            tb, self.dialect.MAV_FRAME_LOCAL_NED, mask, *vals, yaw, yr))

    def landed_state(self) -> int:
        d = self.dialect
        if self.landed:
            return d.MAV_LANDED_STATE_ON_GROUND
        if self.takeoff_pending():
            return d.MAV_LANDED_STATE_TAKEOFF
        if self.mode == "LAND" or (self.mode == "RTL" and self.rtl_stage == "descend"):
            return d.MAV_LANDED_STATE_LANDING
        return d.MAV_LANDED_STATE_IN_AIR

    def battery_thresholds(self) -> tuple[float, float]:
        return 0.15, 0.05

    def _send_sys_status(self) -> None:
        present, enabled, health = self.sys_status_bits()
        self.send(self.mav.sys_status_encode(
            present, enabled, health, 250, int(self._voltage() * 1000),
            int(self.current_a * 100), int(round(self.battery * 100)), 0, 0, 0, 0, 0, 0))

    def _voltage(self) -> float:
        """4S LiPo: 14.0 V empty .. 16.8 V full, minus I R (R = 0.02 ohm)."""
        return 14.0 + 2.8 * self.battery - 0.02 * self.current_a

    def _send_battery_status(self) -> None:
        d = self.dialect
        pct = self.battery
        low, emerg = self.battery_thresholds()
        if pct <= emerg:
            state = d.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        elif pct <= low:
            state = d.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            state = d.MAV_BATTERY_CHARGE_STATE_OK
        cells = [int(self._voltage() * 1000)] + [65535] * 9
        assert self.cfg.quad is not None
        remaining_s = int(pct * self.cfg.quad.battery_mah / 1000.0 * 3600.0
                          / max(self.current_a, 0.1))
        self.send(self.mav.battery_status_encode(
            0, d.MAV_BATTERY_FUNCTION_ALL, d.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            int(self.current_a * 100), int(self.consumed_mah), -1, int(round(pct * 100)),
            remaining_s, state))
