"""The ArduPilot (ArduCopter) flavour: Copter modes, GUIDED, EKF_STATUS_REPORT, AC_Fence.

Modes are Copter's numbers (STABILIZE 0, ALT_HOLD 2, GUIDED 4, LOITER 5, RTL 6, LAND 9,
POSHOLD 16, BRAKE 17); it boots in STABILIZE and streams only HEARTBEAT until asked with
SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM (ArduPilot's stream groups). Position control in
every mode is :class:`sitl_mock.ac_control.ACPosControl`: GUIDED targets are shaped to
WPNAV_SPEED / WPNAV_ACCEL / PSC_JERK_XY (vertically WPNAV_SPEED_UP / _DN, WPNAV_ACCEL_Z),
velocity and acceleration targets stop after GUID_TIMEOUT; a landed Copter ignores targets and
takes off only on MAV_CMD_NAV_TAKEOFF in GUIDED.

Estimator (AP_NavEKF3 via ``send_ekf_status_report``): EKF_STATUS_REPORT (id 193) with a
healthy GPS solution carries flags 0x033F (attitude, velocity horiz/vert, position horiz
rel/abs, vert abs, predicted horiz rel/abs) and before GPS / when the estimate is bad 0x00A7
(constant-position mode). ESTIMATOR_STATUS is not an ArduPilot message: asking for it is
refused with FAILED and the STATUSTEXT "No ap_message for mavlink id (230)"
(``GCS_MAVLINK::set_mavlink_message_id_interval``).

Geofence (``AC_Fence``, ``ArduCopter/fence.cpp``): FENCE_ENABLE (default 0) turns the
FENCE_TYPE fences on (bit 0 max altitude FENCE_ALT_MAX above home, bit 1 circle FENCE_RADIUS
about home, bit 2 the uploaded polygons). A GUIDED position target outside the fence is
rejected (``ModeGuided::set_destination`` → ``check_destination_within_fence``). A new breach
sends "<fences> breached" (e.g. "Polygon fence breached", MAV_SEVERITY_NOTICE) and takes
FENCE_ACTION: 0 report only, 1 RTL (or Land if RTL is refused), 2 Land, 3 SmartRTL → RTL → Land
(no SmartRTL path here: RTL), 4 Brake (or Land), 5 SmartRTL → Land (Land); more than 100 m
outside always lands (AC_FENCE_GIVE_UP_DISTANCE). RTL's altitude is kept below the altitude
fence.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from sitl_mock.ac_control import ACParams, ACPosControl
from sitl_mock.ap_safety import BRAKE_DECEL, BRAKE_SPEED_Z, ArduPilotSafetyMixin
from sitl_mock.controller import AttitudeCommand, Setpoint
from sitl_mock.core import Autopilot
from sitl_mock.estimator import EstimatedState
from sitl_mock.fence import ARDUPILOT_TIMING
from sitl_mock.health import ardupilot_sys_status
from sitl_mock.modes import AP_MODES
from sitl_mock.params import ParamSpec, ardupilot_specs

log = logging.getLogger("sitl_mock.ardupilot")

#: what the ArduPilot flavour can stream (all off until asked, HEARTBEAT at 1 Hz)
DEFAULT_RATES_AP: dict[str, float] = {name: 0.0 for name in (
    "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT",
    "GPS_RAW_INT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN", "SYS_STATUS", "BATTERY_STATUS",
    "EXTENDED_SYS_STATE", "POSITION_TARGET_LOCAL_NED", "VFR_HUD", "SYSTEM_TIME",
    "EKF_STATUS_REPORT", "FENCE_STATUS")}
DEFAULT_RATES_AP["HEARTBEAT"] = 1.0
#: REQUEST_DATA_STREAM groups (ArduCopter GCS_Mavlink.cpp STREAM_*_msgs)
STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    2: ("SYS_STATUS", "GPS_RAW_INT", "FENCE_STATUS"),  # EXTENDED_STATUS
    6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),  # POSITION
    10: ("ATTITUDE",),  # EXTRA1
    11: ("VFR_HUD",),  # EXTRA2
    12: ("SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT"),  # EXTRA3
}
EKF_HEALTHY = 0x033F
EKF_NO_POSITION = 0x00A7
EKF_UNINITIALIZED = 0x0400
_ACCEPTED_MODES = ("STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "RTL", "LAND", "POSHOLD",
                   "BRAKE")


class ArduPilotAutopilot(ArduPilotSafetyMixin, Autopilot):
    """An ArduCopter-like multicopter."""

    flavour = "ardupilot"
    mission_timing = ARDUPILOT_TIMING
    initial_mode = "STABILIZE"
    bytewise_params = False
    default_rates = DEFAULT_RATES_AP

    def __init__(self, cfg, transmit, conditions=None, setpoint_hook=None) -> None:
        self.ac = ACPosControl(ACParams())
        self.guided_takeoff = False
        self._fence_enabled_cmd: bool | None = None
        self._ekf_bad_since: float | None = None
        self._ekf_fs_done = False
        self._bat_low_done = self._bat_crit_done = False
        self._refused_targets_warned = False
        super().__init__(cfg, transmit, conditions, setpoint_hook)

    @classmethod
    def param_specs(cls, sysid: int) -> list[ParamSpec]:
        return ardupilot_specs(sysid)

    def apply_params(self) -> None:
        # the floors are ArduCopter's own (WPNAV_WP_SPEED_MIN 20 cm/s, WPNAV_ACCELERATION_MIN
        # 50 cm/s^2); below them the controller would not move
        p, a = self.p, self.ac.p
        a.speed_xy = max(p("WPNAV_SPEED"), 20.0) / 100.0
        a.speed_up = max(p("WPNAV_SPEED_UP"), 10.0) / 100.0
        a.speed_dn = max(p("WPNAV_SPEED_DN"), 10.0) / 100.0
        a.accel_xy = max(p("WPNAV_ACCEL"), 50.0) / 100.0
        a.accel_z = max(p("WPNAV_ACCEL_Z"), 50.0) / 100.0
        a.jerk_xy, a.jerk_z = max(p("PSC_JERK_XY"), 1.0), max(p("PSC_JERK_Z"), 1.0)
        a.pos_xy_p, a.vel_xy_p = p("PSC_POSXY_P"), p("PSC_VELXY_P")
        a.vel_xy_i, a.vel_xy_d = p("PSC_VELXY_I"), p("PSC_VELXY_D")
        a.pos_z_p, a.vel_z_p, a.vel_z_i = p("PSC_POSZ_P"), p("PSC_VELZ_P"), p("PSC_VELZ_I")
        a.angle_max = math.radians(p("ANGLE_MAX") / 100.0)
        a.yaw_p = p("ATC_ANG_YAW_P")
        rmax = p("ATC_RATE_Y_MAX")
        slew = p("ATC_SLEW_YAW") / 100.0  # get_slew_yaw_max_degs
        a.slew_yaw = math.radians(min(rmax, slew) if rmax > 0 else slew)
        a.accel_yaw = math.radians(p("ATC_ACCEL_Y_MAX") / 100.0)
        a.input_tc = p("ATC_INPUT_TC")
        a.yaw_rate_max = math.radians(rmax) if rmax > 0 else 0.0
        assert self.cfg.quad is not None
        a.hover_thrust = self.cfg.quad.hover_thrust
        self._set_limits(self.mode)

    def _set_limits(self, mode: str) -> None:
        a = self.ac.p
        if mode == "BRAKE":
            # ModeBrake::init: BRAKE_MODE_DECEL_RATE 750 cm/s/s, BRAKE_MODE_SPEED_Z 250 cm/s
            self.ac.limits = (a.speed_xy, BRAKE_DECEL, BRAKE_SPEED_Z, BRAKE_SPEED_Z, BRAKE_DECEL)
        elif mode == "RTL":
            rtl = self.p("RTL_SPEED") / 100.0
            self.ac.limits = (rtl if rtl > 0 else a.speed_xy, a.accel_xy, a.speed_up,
                              a.speed_dn, a.accel_z)
        elif mode == "LAND":
            high = self.p("LAND_SPEED_HIGH") / 100.0
            self.ac.limits = (a.speed_xy, a.accel_xy, a.speed_up,
                              max(high if high > 0 else a.speed_dn, self._land_speed()),
                              a.accel_z)
        else:
            self.ac.limits = (a.speed_xy, a.accel_xy, a.speed_up, a.speed_dn, a.accel_z)

    # ------------------------------------------------------------------ wire
    def heartbeat_custom_mode(self) -> int:
        return AP_MODES[self.mode]

    def capabilities(self) -> int:
        return super().capabilities() | self.dialect.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST

    def version(self) -> int:
        return (4 << 24) | (5 << 16) | (0 << 8) | 255

    def interval_refusal(self, name: str | None, msg_id: int) -> int | None:
        if name is None:
            self.statustext(6, f"No ap_message for mavlink id ({msg_id})")
            return self.dialect.MAV_RESULT_FAILED
        return None

    def cmd_request_message(self, p: tuple, frame):
        d = self.dialect
        msg_id = int(p[0])
        if msg_id != d.MAVLINK_MSG_ID_AUTOPILOT_VERSION and msg_id not in self._names_by_id:
            self.statustext(6, f"No ap_message for mavlink id ({msg_id})")
            return d.MAV_RESULT_FAILED, None
        return super().cmd_request_message(p, frame)

    def on_ready(self) -> None:
        self.statustext(6, "EKF3 IMU0 is using GPS")

    def sys_status_bits(self) -> tuple[int, int, int]:
        return ardupilot_sys_status(self)

    def prearm_ok(self) -> bool:
        """The periodic pre-arm checks (position estimate, battery, fence), not the mode."""
        return self.ready and not self.estimate_bad and self.battery > 0.05 and \
            not (self.fence_limits()[0] and self.fence_breaches)

    def estimator_flags(self) -> int:
        if self.sim_time < 1.0:
            return EKF_UNINITIALIZED
        if not self.ready or self.estimate_bad:
            return EKF_NO_POSITION
        return EKF_HEALTHY

    def send_flavour_message(self, name: str, tb: int, tus: int) -> None:
        if name == "EKF_STATUS_REPORT":
            bad = self.estimate_bad or not self.ready
            v = 1.2 if bad else 0.05
            self.send(self.mav.ekf_status_report_encode(
                self.estimator_flags(), 0.05 if not bad else 0.9, v, 0.05, 0.02, 0.0, 0.0))
        elif name == "FENCE_STATUS":
            if self.fence_limits()[0]:
                kinds = self.fence_breaches
                btype = 0
                if "alt" in kinds:
                    btype = self.dialect.FENCE_BREACH_MAXALT
                if "polygon" in kinds or "circle" in kinds:
                    btype = self.dialect.FENCE_BREACH_BOUNDARY
                self.send(self.mav.fence_status_encode(
                    1 if kinds else 0, self.fence_breach_count, btype,
                    int(self.fence_breach_time * 1000) & 0xFFFFFFFF, 0))

    def _on_request_data_stream(self, msg) -> None:
        """Legacy stream request (GCS_MAVLINK::handle_request_data_stream): a group or all."""
        if not self.for_me(msg.target_system, msg.target_component):
            return
        hz = float(msg.req_message_rate) if msg.start_stop else 0.0
        sid = msg.req_stream_id
        names = [n for g in STREAM_GROUPS.values() for n in g] if sid == 0 \
            else list(STREAM_GROUPS.get(sid, ()))
        for name in names:
            self.set_interval(name, 1.0 / hz if hz > 0 else 0.0)

    # ------------------------------------------------------------------ modes
    def request_mode(self, params: tuple, custom_mode: int | None) -> tuple[int, int]:
        d = self.dialect
        number = custom_mode if custom_mode is not None else int(params[1])
        command = d.MAVLINK_MSG_ID_SET_MODE if custom_mode is not None else d.MAV_CMD_DO_SET_MODE
        name = next((k for k, v in AP_MODES.items() if v == number), None)
        if name is None or name not in _ACCEPTED_MODES:
            return d.MAV_RESULT_FAILED, command
        needs_pos = name in ("GUIDED", "LOITER", "RTL", "POSHOLD", "BRAKE")
        if needs_pos and (not self.ready or self.estimate_bad):
            self.statustext(4, f"Flight mode change failed: {name} needs position")
            return d.MAV_RESULT_FAILED, command
        self.set_mode(name)
        return d.MAV_RESULT_ACCEPTED, command

    def on_mode_change(self, old: str, new: str, reason: str) -> None:
        if new != "GUIDED":
            self.guided_takeoff = False
        if new == "GUIDED" and old != "GUIDED":
            self.ext_sp = None
        self.fence_mode_changed()
        self._set_limits(new)
        if not self.landed:
            self.ac.reset(self.est)  # the desired trajectory starts where the vehicle is

    def behaviour_setpoint(self, t: float) -> Setpoint | None:
        mode = self.mode
        e = self.est
        x, y, z, yaw = self.hold_point
        if mode == "GUIDED":
            if self.guided_takeoff:
                return self._takeoff_sp(e)
            if self.ext_sp is None:
                return Setpoint(vx=0.0, vy=0.0, vz=0.0, yaw=e.yaw)
            self._guided_timeout(t)
            return self.ext_sp
        if mode == "LAND":
            return Setpoint(x=x, y=y, vz=self._land_speed(), yaw=yaw)
        if mode == "RTL":
            return self._rtl_sp(e)
        # LOITER, BRAKE, POSHOLD, ALT_HOLD, STABILIZE: stop and hold (no pilot input)
        return Setpoint(vx=0.0, vy=0.0, vz=0.0, yaw=yaw)

    def _takeoff_sp(self, e) -> Setpoint:
        x, y, _z, yaw = self.hold_point
        zt = self.takeoff_target_z
        if e.z <= zt + 0.15 and abs(e.vz) < 0.3 and not self.landed:
            # reached: ArduPilot stays in GUIDED holding the takeoff position
            self.guided_takeoff = False
            self.ext_sp = Setpoint(x=x, y=y, z=zt, yaw=yaw)
            self.ext_sp_type_mask = 0
            self.sp_last = self.sim_time
        return Setpoint(x=x, y=y, z=zt, yaw=yaw)

    def _land_speed(self) -> float:
        alt = -self.est.z
        if alt > self.p("LAND_ALT_LOW") / 100.0:
            high = self.p("LAND_SPEED_HIGH") / 100.0
            return high if high > 0 else self.p("WPNAV_SPEED_DN") / 100.0
        return self.p("LAND_SPEED") / 100.0

    def _rtl_alt(self) -> float:
        alt = self.p("RTL_ALT") / 100.0
        on, alt_max, _ = self.fence_limits()
        if on and alt_max is not None:
            alt = min(alt, alt_max - self.p("FENCE_MARGIN"))
        return alt

    def _rtl_sp(self, e) -> Setpoint:
        x, y, z, yaw = self.hold_point
        if self.rtl_stage == "climb":
            zt = min(z, -self._rtl_alt())
            if e.z <= zt + 0.3:
                self.rtl_stage = "return"
                self.hold_point = (x, y, zt, yaw)
            return Setpoint(x=x, y=y, z=zt, yaw=yaw)
        if self.rtl_stage == "return":
            if math.hypot(e.x, e.y) < 0.5 and math.hypot(e.vx, e.vy) < 0.3:
                self.rtl_stage = "descend"
                self.hold_point = (0.0, 0.0, z, yaw)
                self._set_limits("LAND")
            return Setpoint(x=0.0, y=0.0, z=z, yaw=yaw)
        return Setpoint(x=0.0, y=0.0, vz=self._land_speed(), yaw=yaw)

    def _guided_timeout(self, t: float) -> None:
        """GUID_TIMEOUT: velocity/acceleration targets expire -> zero velocity (stop, hold)."""
        sp = self.ext_sp
        if sp is None or (sp.vx != sp.vx and sp.afx != sp.afx and sp.vz != sp.vz):
            return
        if t - self.sp_last > self.p("GUID_TIMEOUT"):
            log.info("sys %d guided timeout: stopping", self.cfg.sysid)
            stop = Setpoint(vx=0.0, vy=0.0, vz=0.0, yaw=self.est.yaw)
            cur = self.ac.input
            if sp.has_position() and cur is not None:
                stop = Setpoint(x=cur.x, y=cur.y, z=cur.z, yaw=sp.yaw)
            self.ext_sp = stop
            self.ac.set_target(stop)

    def control(self, sp: Setpoint, s: EstimatedState) -> AttitudeCommand:
        if sp is not self.ac._last_given:
            self.ac.set_target(sp)
            self.ac._last_given = sp
        return self.ac.update(s, self.dt)

    def reset_control(self) -> None:
        self.ac.initialised = False
        self.ac._last_given = None

    def wants_up(self, sp: Setpoint) -> bool:
        return self.guided_takeoff  # ArduPilot does not take off without NAV_TAKEOFF

    def takeoff_pending(self) -> bool:
        return self.guided_takeoff

    def accept_setpoint_mode(self) -> bool:
        return self.mode == "GUIDED"  # ArduPilot ignores position targets outside GUIDED

    def setpoint_allowed(self, sp: Setpoint) -> bool:
        if self.guided_takeoff:
            return False  # the takeoff completes first
        if self.landed:
            return False  # a landed Copter ignores targets (NAV_TAKEOFF first)
        if sp.has_position():
            x = sp.x if sp.x == sp.x else self.est.x
            y = sp.y if sp.y == sp.y else self.est.y
            z = sp.z if sp.z == sp.z else self.est.z
            if self.fence_breached_at(x, y, z):
                self.setpoints_refused += 1
                if not self._refused_targets_warned:
                    self._refused_targets_warned = True
                    log.warning("sys %d GUIDED target outside the fence rejected",
                                self.cfg.sysid)
                return False
        return True

    # ------------------------------------------------------------------ commands
    def extra_commands(self) -> dict[int, Callable]:
        return {self.dialect.MAV_CMD_DO_FENCE_ENABLE: self._cmd_fence_enable}

    def arm_refusal(self) -> str | None:
        if not self.ready or self.estimate_bad:
            return "Need Position Estimate"
        if not self.landed:
            return "Vehicle not landed"
        if self.battery <= 0.05:
            return "Battery too low"
        if self.mode in ("RTL", "LAND", "AUTO"):
            return "Mode not armable"
        if self.fence_limits()[0] and self.fence_breaches:
            return "vehicle outside fence"
        return None

    def arm_text(self, reason: str) -> str:
        return "PreArm: " + reason

    def on_arm(self) -> None:
        self._bat_low_done = self._bat_crit_done = False
        self._ekf_fs_done = False

    def on_disarm_hook(self, reason: str) -> None:
        self.guided_takeoff = False

    def cmd_takeoff(self, p: tuple, frame: int | None) -> tuple[int, Callable | None]:
        d = self.dialect
        alt = p[6]
        # ArduPilot: GUIDED, armed, on the ground; param7 is the altitude above home
        if self.mode != "GUIDED" or not self.armed or not self.landed:
            self.statustext(4, "Takeoff failed: needs armed, landed, GUIDED")
            return d.MAV_RESULT_FAILED, None
        rel = alt if math.isfinite(alt) and alt > 0 else 1.0

        def go() -> None:
            self.guided_takeoff = True
            self.capture_hold()
            self.takeoff_target_z = self.ground_z() - rel
            x, y, _, yaw = self.hold_point
            self.hold_point = (x, y, self.takeoff_target_z, yaw)
            self.ac.initialised = False

        return d.MAV_RESULT_ACCEPTED, go

    def cmd_reposition(self, p: tuple, frame):
        """DO_REPOSITION: fly to lat/lon/alt in GUIDED."""
        d = self.dialect
        if not self.ready or not self.armed or self.landed:
            return self.reject(), None
        x, y, z = self.reposition_target(p, frame)
        e = self.est

        def go() -> None:
            yaw = math.radians(p[3]) if math.isfinite(p[3]) else e.yaw
            self.set_mode("GUIDED")
            self.ext_sp = Setpoint(x=x, y=y, z=z, yaw=yaw)
            self.sp_last = self.sim_time

        return d.MAV_RESULT_ACCEPTED, go

    def cmd_change_speed(self, p: tuple, frame):
        if p[1] > 0:
            self.params.set("WPNAV_SPEED", max(20.0, min(2000.0, float(p[1]) * 100.0)))
        return self.dialect.MAV_RESULT_ACCEPTED, None

ArduPilotAutopilot._HANDLERS = dict(Autopilot._HANDLERS)
ArduPilotAutopilot._HANDLERS["REQUEST_DATA_STREAM"] = ArduPilotAutopilot._on_request_data_stream
