"""The mock autopilot: commander/navigator state machine, failsafes, telemetry, physics.

Transport-free: :meth:`Autopilot.handle` takes decoded MAVLink messages, :meth:`Autopilot.step`
advances simulated time by one physics step (dt = 1/250 s) and everything the vehicle says
goes out through the ``transmit(bytes)`` callback. The UDP runner (:mod:`sitl_mock.runner`)
adds the network, the real-time pacing and the link faults.

All times are simulated seconds since boot; ``time_boot_ms`` on the wire is that time.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from sitl_mock.controller import NAN, PositionController, Setpoint
from sitl_mock.faults import FaultEvent, FaultSchedule, LinkConditions, WindModel
from sitl_mock.geo import MapProjection
from sitl_mock.modes import AP_MODES, PX4_MODES, custom_mode, px4_mode_from_main_sub
from sitl_mock.physics import GRAVITY, QuadParams, Quadrotor, wrap_pi

log = logging.getLogger("sitl_mock.autopilot")

PHYSICS_HZ = 250.0
FORCE_MAGIC = 21196  # param2 of COMPONENT_ARM_DISARM to force (PX4 and ArduPilot)


def load_dialect(autopilot: str):
    """pymavlink dialect module: common for PX4, ardupilotmega for ArduPilot."""
    if autopilot == "ardupilot":
        from pymavlink.dialects.v20 import ardupilotmega as dialect
    else:
        from pymavlink.dialects.v20 import common as dialect
    return dialect


# default telemetry rates in Hz (PX4 flavour; ArduPilot streams nothing until asked)
DEFAULT_RATES_PX4: dict[str, float] = {
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 30.0,
    "GLOBAL_POSITION_INT": 10.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "GPS_GLOBAL_ORIGIN": 0.2,
    "SYS_STATUS": 2.0,
    "BATTERY_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 5.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "VFR_HUD": 4.0,
    "ATTITUDE_QUATERNION": 0.0,
    "ALTITUDE": 0.0,
    "SYSTEM_TIME": 0.0,
    "ESTIMATOR_STATUS": 1.0,
    "HEARTBEAT": 1.0,
}
STREAMABLE = tuple(DEFAULT_RATES_PX4) + ("EKF_STATUS_REPORT",)  # the last: ardupilotmega only


def px4_params(sysid: int) -> dict[str, tuple[str, float]]:
    """PX4 parameters the mock honours: name -> (type 'i'/'f', value)."""
    return {
        "MAV_SYS_ID": ("i", sysid),
        "SYS_HITL": ("i", 0),
        "MIS_TAKEOFF_ALT": ("f", 2.5),
        "MPC_TKO_SPEED": ("f", 1.5),
        "MPC_LAND_SPEED": ("f", 0.7),
        "MPC_XY_CRUISE": ("f", 5.0),
        "MPC_Z_VEL_MAX_DN": ("f", 1.5),
        "COM_OF_LOSS_T": ("f", 1.0),
        "COM_OBL_ACT": ("i", 0),  # offboard loss action: 0 Land, 1 Hold, 2 Return
        "COM_FAIL_ACT_T": ("f", 5.0),  # Hold this long before the offboard-loss action
        "COM_DL_LOSS_T": ("i", 10),
        "NAV_DLL_ACT": ("i", 2),  # 0 off, 2 RTL, 3 Land
        "COM_DISARM_LAND": ("f", 2.0),
        "COM_DISARM_PRFLT": ("f", 10.0),
        "RTL_RETURN_ALT": ("f", 15.0),
        "BAT_LOW_THR": ("f", 0.15),
        "BAT_EMERGEN_THR": ("f", 0.05),  # RTL at BAT_LOW_THR, Land at BAT_EMERGEN_THR
    }


def ap_params(sysid: int) -> dict[str, tuple[str, float]]:
    """ArduPilot Copter parameters the mock honours (ArduPilot units)."""
    return {
        "SYSID_THISMAV": ("i", sysid),
        "GUID_TIMEOUT": ("f", 3.0),
        "RTL_ALT": ("i", 1500),  # cm
        "WPNAV_SPEED": ("f", 500.0),  # cm/s
        "LAND_SPEED": ("i", 50),  # cm/s
        "PILOT_SPEED_UP": ("i", 250),  # cm/s, also the guided takeoff climb rate
        "FS_GCS_ENABLE": ("i", 1),  # 1: RTL on GCS heartbeat loss
        "FS_GCS_TIMEOUT": ("f", 10.0),
        "DISARM_DELAY": ("i", 10),
    }


@dataclass
class AutopilotConfig:
    """Everything that makes one vehicle; see ``python -m sitl_mock --help``."""

    sysid: int = 1
    compid: int = 1
    autopilot: str = "px4"  # "px4" | "ardupilot"
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    seed: int = 0
    ready_delay: float = 3.0  # s of simulated time without a position estimate
    faults: FaultSchedule = field(default_factory=FaultSchedule)
    rates: dict[str, float] = field(default_factory=dict)  # overrides, Hz
    params: dict[str, float] = field(default_factory=dict)  # overrides by name
    offboard_loss_action: str | None = None  # "hold" | "land" | "hold_then_land" | "rtl"
    battery_percent: float = 100.0
    quad: QuadParams = field(default_factory=QuadParams)

    def __post_init__(self) -> None:
        if self.autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"autopilot must be px4 or ardupilot, not {self.autopilot!r}")
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be in 1..255, not {self.sysid}")


# MAV_SYS_STATUS_SENSOR bits
_S_GYRO, _S_ACC, _S_MAG, _S_BARO, _S_GPS = 1, 2, 4, 8, 32
_S_RATE, _S_ATT, _S_YAW, _S_ALT, _S_XY, _S_MOT = 1024, 2048, 4096, 8192, 16384, 32768
_S_AHRS, _S_BATT, _S_PREARM = 1 << 21, 1 << 25, 1 << 28


class Autopilot:
    """One PX4-like or ArduPilot-like multicopter."""

    def __init__(
        self,
        cfg: AutopilotConfig,
        transmit: Callable[[bytes], None],
        conditions: LinkConditions | None = None,
        setpoint_hook: Callable[[int, bool], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.px4 = cfg.autopilot == "px4"
        self.dialect = load_dialect(cfg.autopilot)
        d = self.dialect
        self.mav = d.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self.mav.robust_parsing = True
        self.transmit = transmit
        self.conditions = conditions or LinkConditions()
        self.setpoint_hook = setpoint_hook
        self.dt = 1.0 / PHYSICS_HZ
        self.steps = 0
        self.sim_time = 0.0

        self.proj = MapProjection(*cfg.home)
        self.quad = Quadrotor(cfg.quad, self.dt)
        self.ctrl = PositionController()
        self.ctrl.params.thr_hover = cfg.quad.hover_thrust
        self.wind = WindModel(cfg.seed * 1000 + cfg.sysid)
        self.faults = cfg.faults

        base = px4_params(cfg.sysid) if self.px4 else ap_params(cfg.sysid)
        for name, value in cfg.params.items():
            if name not in base:
                raise ValueError(f"unknown parameter {name!r} for {cfg.autopilot}")
            base[name] = (base[name][0], value)
        if cfg.offboard_loss_action is not None and self.px4:
            choice = {"hold": (1, None), "land": (0, 0.0), "hold_then_land": (0, None),
                      "rtl": (2, None)}.get(cfg.offboard_loss_action)
            if choice is None:
                raise ValueError("offboard_loss_action must be hold, land, hold_then_land "
                                 "or rtl")
            base["COM_OBL_ACT"] = ("i", choice[0])
            if choice[1] is not None:
                base["COM_FAIL_ACT_T"] = ("f", choice[1])
        self.params = base
        self._param_names = list(base)

        # streams: name -> [interval_s (0 = off), next_due]
        defaults = DEFAULT_RATES_PX4 if self.px4 else dict.fromkeys(DEFAULT_RATES_PX4, 0.0)
        self.default_rates = dict(defaults)
        self.default_rates["HEARTBEAT"] = 1.0  # both flavours, always
        if not self.px4:
            self.default_rates["EKF_STATUS_REPORT"] = 0.0
        for name, hz in cfg.rates.items():
            if name not in self.default_rates:
                raise ValueError(f"{cfg.autopilot} cannot stream {name}")
            if not (hz >= 0 and math.isfinite(hz)):
                raise ValueError(f"rate of {name} must be >= 0 Hz, not {hz}")
            self.default_rates[name] = hz
        self.streams: dict[str, list[float]] = {}
        for name, hz in self.default_rates.items():
            self.streams[name] = [1.0 / hz if hz > 0 else 0.0, 0.0]
        self._msg_ids = {name: getattr(d, f"MAVLINK_MSG_ID_{name}") for name in self.streams}
        self._names_by_id = {v: k for k, v in self._msg_ids.items()}
        self._next_tel_due = 0.0

        # commander state
        self.armed = False
        self.mode = "HOLD" if self.px4 else "STABILIZE"
        self.ready = False
        self.crashed = False
        self.landed = True
        self.ever_armed_at: float | None = None
        self.armed_at = 0.0
        self.flew_since_arming = False
        self.landed_since = 0.0
        self._near_ground_time = 0.0
        self.battery = max(0.0, min(1.0, cfg.battery_percent / 100.0))
        self.consumed_mah = 0.0
        self.current_a = 0.0
        self._bat_low_done = False
        self._bat_emerg_done = False
        self.failsafe: str | None = None

        # setpoints
        self.ext_sp: Setpoint | None = None  # last accepted external setpoint
        self.ext_sp_type_mask = 0
        self.sp_last = -math.inf
        self.sp_stream_start = -math.inf
        self._offboard_hold_since: float | None = None
        self.hold_point = (0.0, 0.0, 0.0, 0.0)  # x, y, z, yaw
        self.takeoff_target_z = 0.0
        self._ramp_z = 0.0
        self.ap_guided_takeoff = False
        self.rtl_stage = "climb"
        self._rtl_point = (0.0, 0.0)
        self.active_sp: Setpoint | None = None

        # link state
        self.gcs_last_heartbeat: float | None = None
        self._gcs_loss_done = False
        self.gcs_sysid = 255
        self.gcs_compid = 190
        self.sent_counts: dict[int, int] = {}

    # ------------------------------------------------------------------ time / physics
    def step(self) -> None:
        """Advance one physics step: faults, failsafes, modes, control, physics, telemetry."""
        self.steps += 1
        t = self.steps * self.dt
        self.sim_time = t
        if self.faults.events:
            arm_t = None if self.ever_armed_at is None else t - self.ever_armed_at
            for ev in self.faults.pop_due(t, arm_t):
                self._apply_fault(ev)
        self.conditions.expire(t)
        if not self.ready and t >= self.cfg.ready_delay:
            self._become_ready()
        if self.armed:
            self._failsafes(t)
        self._control_and_physics(t)
        self._battery(t)
        if not self.crashed:
            if t >= self._next_tel_due:
                self._telemetry(t)

    def _control_and_physics(self, t: float) -> None:
        s = self.quad.state
        sp = self._behaviour_setpoint(t) if self.armed else None
        self.active_sp = sp
        if self.armed and self.landed and sp is not None and self._wants_up(sp):
            self.landed = False
            self.flew_since_arming = True
            self._near_ground_time = 0.0
            log.debug("liftoff at %.2f", t)
        if not self.armed:
            cmd = (0.0, 0.0, s.yaw, 0.0)
            self.ctrl.reset()
            self.ctrl.yaw_sp = NAN
        elif self.landed or sp is None:
            cmd = (0.0, 0.0, s.yaw, 0.08)  # spinning at idle
            self.ctrl.reset()
            self.ctrl.yaw_sp = NAN
        else:
            c = self.ctrl.update(sp, s, self.dt)
            cmd = (c.roll, c.pitch, c.yaw, c.thrust)
        if self.wind.active:
            wn, we, wd = self.wind.update(t, self.dt)
        else:
            wn = we = wd = 0.0
        self.quad.step(cmd[0], cmd[1], cmd[2], cmd[3], wn, we, wd)
        # land detector: near the ground, slow, not trying to climb, for 0.5 s
        if not self.landed:
            slow = abs(s.vz) < 0.25 and s.vx * s.vx + s.vy * s.vy < 0.09
            if s.z > -0.05 and slow and (sp is None or not self._wants_up(sp)):
                self._near_ground_time += self.dt
                if self._near_ground_time >= 0.5:
                    self._on_landed(t)
            else:
                self._near_ground_time = 0.0

    def _wants_up(self, sp: Setpoint) -> bool:
        if self._takeoff_pending():
            return True
        if not self.px4:
            return False  # ArduPilot does not take off without NAV_TAKEOFF
        s = self.quad.state
        if sp.z == sp.z:
            return sp.z < s.z - 0.2
        if sp.vz == sp.vz:
            return sp.vz < -0.1
        if sp.afz == sp.afz:
            return sp.afz < -0.5
        return False

    def _on_landed(self, t: float) -> None:
        self.landed = True
        self.landed_since = t
        self.ctrl.reset()
        log.info("sys %d landed at %.2f", self.cfg.sysid, t)

    # ------------------------------------------------------------------ behaviours
    def _behaviour_setpoint(self, t: float) -> Setpoint | None:
        mode = self.mode
        s = self.quad.state
        if mode == "OFFBOARD" or (mode == "GUIDED" and not self.ap_guided_takeoff):
            if self.ext_sp is None:
                return self._hold_sp()
            if not self.px4:
                self._guided_timeout(t)
            return self.ext_sp
        if mode == "TAKEOFF" or (mode == "GUIDED" and self.ap_guided_takeoff):
            return self._takeoff_sp()
        if mode == "LAND":
            return self._land_sp()
        if mode == "RTL":
            return self._rtl_sp(s)
        return self._hold_sp()

    def _hold_sp(self) -> Setpoint:
        x, y, z, yaw = self.hold_point
        return Setpoint(x=x, y=y, z=z, vx=0.0, vy=0.0, vz=0.0, yaw=yaw)

    def _capture_hold(self) -> None:
        s = self.quad.state
        self.hold_point = (s.x, s.y, s.z if not self.landed else 0.0, s.yaw)

    def _takeoff_sp(self) -> Setpoint:
        x, y, _z, yaw = self.hold_point
        if self.px4:
            speed = self._p("MPC_TKO_SPEED")
        else:
            speed = self._p("PILOT_SPEED_UP") / 100.0
        zt = self.takeoff_target_z
        s = self.quad.state
        self._ramp_z = max(zt, self._ramp_z - speed * self.dt)
        vz = -speed if self._ramp_z > zt else 0.0
        if s.z <= zt + 0.15 and self._ramp_z <= zt:
            # reached: PX4 goes to Hold, ArduPilot stays in Guided holding the target
            self.hold_point = (x, y, zt, yaw)
            if self.px4:
                self._set_mode("HOLD", "takeoff complete", capture=False)
            else:
                self.ap_guided_takeoff = False
                self.ext_sp = Setpoint(x=x, y=y, z=zt, yaw=yaw)
                self.ext_sp_type_mask = 0
                self.sp_last = self.sim_time
            return self._hold_sp()
        return Setpoint(x=x, y=y, z=self._ramp_z, vx=0.0, vy=0.0, vz=vz, yaw=yaw)

    def _land_speed(self) -> float:
        alt = -self.quad.state.z
        if self.px4:
            slow, fast = self._p("MPC_LAND_SPEED"), self._p("MPC_Z_VEL_MAX_DN")
            if alt <= 5.0:
                return slow
            if alt >= 10.0:
                return fast
            return slow + (fast - slow) * (alt - 5.0) / 5.0
        slow = self._p("LAND_SPEED") / 100.0
        return slow if alt <= 10.0 else 1.5

    def _land_sp(self) -> Setpoint:
        x, y, _z, yaw = self.hold_point
        return Setpoint(x=x, y=y, vx=0.0, vy=0.0, vz=self._land_speed(), yaw=yaw)

    def _rtl_alt(self) -> float:
        return self._p("RTL_RETURN_ALT") if self.px4 else self._p("RTL_ALT") / 100.0

    def _rtl_sp(self, s) -> Setpoint:
        x, y, z, yaw = self.hold_point
        if self.rtl_stage == "climb":
            zt = min(z, -self._rtl_alt())
            if s.z <= zt + 0.3:
                self.rtl_stage = "return"
                self._rtl_point = (s.x, s.y)
                self.hold_point = (s.x, s.y, zt, yaw)
            return Setpoint(x=x, y=y, z=zt, yaw=yaw)
        if self.rtl_stage == "return":
            speed = self._p("MPC_XY_CRUISE") if self.px4 else self._p("WPNAV_SPEED") / 100.0
            px, py = self._rtl_point
            dist = math.hypot(px, py)
            step = speed * self.dt
            if dist <= step:
                px, py, vx, vy = 0.0, 0.0, 0.0, 0.0
            else:
                vx, vy = -px / dist * speed, -py / dist * speed
                px, py = px + vx * self.dt, py + vy * self.dt
            self._rtl_point = (px, py)
            if px == 0.0 and py == 0.0 and math.hypot(s.x, s.y) < 0.5 \
                    and math.hypot(s.vx, s.vy) < 0.3:
                self.rtl_stage = "descend"
                self.hold_point = (0.0, 0.0, z, yaw)
            return Setpoint(x=px, y=py, z=z, vx=vx, vy=vy, vz=0.0, yaw=yaw)
        return self._land_sp()

    def _guided_timeout(self, t: float) -> None:
        """ArduPilot GUID_TIMEOUT: velocity/acceleration targets expire -> stop and hold."""
        sp = self.ext_sp
        if sp is None or sp.has_position():
            return
        if t - self.sp_last > self._p("GUID_TIMEOUT"):
            log.info("sys %d guided timeout: stopping", self.cfg.sysid)
            s = self.quad.state
            self.ext_sp = Setpoint(x=s.x, y=s.y, z=s.z, yaw=s.yaw)

    # ------------------------------------------------------------------ failsafes
    def _failsafes(self, t: float) -> None:
        s = self.quad.state
        # auto disarm: landed (preflight or after landing)
        if self.landed:
            if self.px4:
                limit = self._p("COM_DISARM_LAND") if self.flew_since_arming \
                    else self._p("COM_DISARM_PRFLT")
                since = self.landed_since if self.flew_since_arming else self.armed_at
            else:
                limit = 1.0 if self.mode in ("LAND", "RTL") and self.flew_since_arming \
                    else float(self._p("DISARM_DELAY"))
                since = max(self.landed_since, self.armed_at)
            if limit > 0 and t - since >= limit and not self._takeoff_pending():
                self._disarm("auto disarm: landed")
                return
        if self.px4 and self.mode == "OFFBOARD" and t - self.sp_last > self._p("COM_OF_LOSS_T"):
            # PX4: Hold for COM_FAIL_ACT_T, then the COM_OBL_ACT action (0 Land, 1 Hold, 2 RTL)
            action = self._offboard_loss_mode()
            if action == "HOLD" or self._p("COM_FAIL_ACT_T") > 0.0:
                self._failsafe("offboard signal lost", "HOLD")
                self._offboard_hold_since = t if action != "HOLD" else None
            else:
                self._failsafe("offboard signal lost", action)
        if self._offboard_hold_since is not None and self.mode == "HOLD":
            if t - self._offboard_hold_since >= self._p("COM_FAIL_ACT_T"):
                self._offboard_hold_since = None
                self._failsafe("offboard signal lost", self._offboard_loss_mode())
        # ground-station heartbeat loss
        if self.gcs_last_heartbeat is not None and not self._gcs_loss_done and not self.landed:
            timeout = self._p("COM_DL_LOSS_T") if self.px4 else self._p("FS_GCS_TIMEOUT")
            enabled = (self._p("NAV_DLL_ACT") if self.px4 else self._p("FS_GCS_ENABLE")) != 0
            if enabled and t - self.gcs_last_heartbeat > timeout:
                self._gcs_loss_done = True
                act = "LAND" if self.px4 and int(self._p("NAV_DLL_ACT")) == 3 else "RTL"
                if self.mode not in ("LAND", "RTL"):
                    self._failsafe("no connection to ground station", act)
        # battery
        if not self.landed:
            low = self._p("BAT_LOW_THR") if self.px4 else 0.15
            emerg = self._p("BAT_EMERGEN_THR") if self.px4 else 0.05
            if not self._bat_emerg_done and self.battery <= emerg:
                self._bat_emerg_done = self._bat_low_done = True
                if self.mode != "LAND":
                    self._failsafe("battery emergency", "LAND")
            elif not self._bat_low_done and self.battery <= low:
                self._bat_low_done = True
                if self.mode not in ("LAND", "RTL"):
                    self._failsafe("low battery", "RTL")
        del s

    def _offboard_loss_mode(self) -> str:
        return {0: "LAND", 1: "HOLD", 2: "RTL"}.get(int(self._p("COM_OBL_ACT")), "LAND")

    def _takeoff_pending(self) -> bool:
        return (self.mode == "TAKEOFF" and self.px4) or self.ap_guided_takeoff

    def _failsafe(self, reason: str, mode: str) -> None:
        self.failsafe = reason
        log.warning("sys %d failsafe: %s -> %s", self.cfg.sysid, reason, mode)
        self._statustext(4 if mode == "HOLD" else 2, f"Failsafe: {reason} - {mode}")
        if not self.px4 and mode == "HOLD":
            mode = "BRAKE"
        self._set_mode(mode, reason, announce=False)

    def _battery(self, t: float) -> None:
        self.current_a = self.quad.current_a(self.armed)
        mah = self.current_a * self.dt / 3.6
        self.consumed_mah += mah
        self.battery = max(0.0, self.battery - mah / self.cfg.quad.battery_mah)

    # ------------------------------------------------------------------ state changes
    def _become_ready(self) -> None:
        self.ready = True
        log.info("sys %d position estimate ready at %.2f", self.cfg.sysid, self.sim_time)
        if self.px4:
            self._statustext(6, "[ekf2] position estimate valid, home set")
            self._send_named("HOME_POSITION")
            self._send_named("GPS_GLOBAL_ORIGIN")
        else:
            self._statustext(6, "EKF3 IMU0 is using GPS")
        self._capture_hold()

    def _set_mode(self, mode: str, reason: str = "", announce: bool = True,
                  capture: bool = True) -> None:
        if mode == self.mode and mode not in ("RTL", "LAND"):
            return
        old = self.mode
        self.mode = mode
        if capture:
            self._capture_hold()
        if mode != "HOLD" or reason != "offboard signal lost":
            self._offboard_hold_since = None
        if mode == "RTL":
            self.rtl_stage = "descend" if self.landed else "climb"
        if mode != "GUIDED":
            self.ap_guided_takeoff = False
        if not self.px4 and mode == "GUIDED" and old != "GUIDED":
            self.ext_sp = None
        if mode in ("OFFBOARD", "GUIDED") and reason == "":
            self.failsafe = None
        log.info("sys %d mode %s -> %s %s", self.cfg.sysid, old, mode, reason)
        if announce:
            self._statustext(6, f"Mode: {mode}")

    def _arm(self) -> None:
        self.armed = True
        self.armed_at = self.sim_time
        if self.ever_armed_at is None:
            self.ever_armed_at = self.sim_time
        self.flew_since_arming = False
        self.landed_since = self.sim_time
        self._gcs_loss_done = False
        self._bat_low_done = self._bat_emerg_done = False
        self.failsafe = None
        self._capture_hold()
        if self.mode == "TAKEOFF":
            self._ramp_z = 0.0
        self._statustext(6, "Armed by external command")
        log.info("sys %d armed at %.2f", self.cfg.sysid, self.sim_time)

    def _disarm(self, reason: str) -> None:
        self.armed = False
        self.ap_guided_takeoff = False
        self._statustext(6, f"Disarmed ({reason})")
        log.info("sys %d disarmed at %.2f: %s", self.cfg.sysid, self.sim_time, reason)
        if self.px4 and self.mode in ("TAKEOFF", "LAND", "RTL"):
            self.mode = "HOLD"

    def _apply_fault(self, ev: FaultEvent) -> None:
        t = self.sim_time
        log.warning("sys %d fault at %.2f: %s", self.cfg.sysid, t, ev.kind)
        s = self.quad.state
        if ev.kind == "wind":
            self.wind.set_steady(ev, t)
        elif ev.kind == "gust":
            self.wind.add_gust(ev, t)
        elif ev.kind == "push":
            s.x += ev.vector_ned[0]
            s.y += ev.vector_ned[1]
            s.z = min(0.0, s.z + ev.vector_ned[2])
            if s.z < 0.0:
                s.on_ground = False
        elif ev.kind in ("packet_loss", "latency", "link_cut"):
            self.conditions.apply(ev, t)
        elif ev.kind == "crash":
            self.crashed = True
            self.conditions.crashed = True
            self.armed = False
        elif ev.kind == "battery":
            self.battery = ev.percent / 100.0

    # ------------------------------------------------------------------ incoming
    def handle(self, msg) -> None:
        """React to one decoded MAVLink message from the ground."""
        if self.crashed:
            return
        name = msg.get_type()
        if name == "BAD_DATA":
            return
        handler = self._HANDLERS.get(name)
        if handler is not None:
            handler(self, msg)

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.cfg.sysid):
            return False
        return target_component is None or target_component in (0, self.cfg.compid)

    def _on_heartbeat(self, msg) -> None:
        if msg.type == self.dialect.MAV_TYPE_GCS and msg.get_srcSystem() != self.cfg.sysid:
            self.gcs_last_heartbeat = self.sim_time
            self.gcs_sysid = msg.get_srcSystem()
            self.gcs_compid = msg.get_srcComponent()

    def _on_command_long(self, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        self._command(msg, msg.command, params, None)

    def _on_command_int(self, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                  msg.z)
        self._command(msg, msg.command, params, msg.frame)

    def _on_set_mode(self, msg) -> None:
        if msg.target_system != self.cfg.sysid:
            return
        d = self.dialect
        if self.px4:
            main = (msg.custom_mode >> 16) & 0xFF
            sub = (msg.custom_mode >> 24) & 0xFF
            result = self._request_mode_px4(main, sub)
            command = d.MAV_CMD_DO_SET_MODE
        else:
            result = self._request_mode_ap(msg.custom_mode)
            command = d.MAVLINK_MSG_ID_SET_MODE
        self._ack(msg, command, result)

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:
            self._send(self.mav.timesync_encode(int(self.sim_time * 1e9), msg.ts1))

    def _on_set_position_target_local_ned(self, msg) -> None:
        # PX4 and ArduPilot take setpoints addressed to their own system id only
        if msg.target_system != self.cfg.sysid or msg.target_component not in (0, 1):
            return
        ok = msg.coordinate_frame == self.dialect.MAV_FRAME_LOCAL_NED
        m = msg.type_mask
        sp = None
        if ok:
            sp = self._setpoint_from(m, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz,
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
            sp = self._setpoint_from(m, x, y, z, msg.vx, msg.vy, msg.vz, msg.afx,
                                     msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
            ok = sp is not None
        self._accept_setpoint(msg, sp, m, ok)

    @staticmethod
    def _setpoint_from(m: int, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate):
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
        if any(v == v and not math.isfinite(v) for v in vals):
            return None
        if sp.yaw == sp.yaw:
            sp.yaw = wrap_pi(sp.yaw)
        return sp

    def _accept_setpoint(self, msg, sp: Setpoint | None, type_mask: int, ok: bool) -> None:
        t = self.sim_time
        if ok and not self.px4 and self.mode != "GUIDED":
            ok = False  # ArduPilot ignores position targets outside GUIDED
        if self.setpoint_hook is not None:
            self.setpoint_hook(msg.get_msgId(), ok)
        if not ok or sp is None:
            return
        if t - self.sp_last > 0.5:
            self.sp_stream_start = t
        self.sp_last = t
        self.ext_sp_type_mask = type_mask
        if not self.px4 and self.ap_guided_takeoff:
            return  # ArduPilot finishes the takeoff first
        self.ext_sp = sp

    def offboard_stream_ok(self) -> bool:
        """Setpoints above 2 Hz (no gap > 0.5 s) for at least 1 s, the last one fresh."""
        t = self.sim_time
        return t - self.sp_last <= 0.5 and self.sp_last - self.sp_stream_start >= 1.0 - 1e-9

    def _on_param_request_read(self, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if msg.param_index >= 0:
            if msg.param_index < len(self._param_names):
                self._send_param(self._param_names[msg.param_index])
            return
        if name in self.params:
            self._send_param(name)

    def _on_param_request_list(self, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        for name in self._param_names:
            self._send_param(name)

    def _on_param_set(self, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if name not in self.params:
            return
        kind, _ = self.params[name]
        if kind == "i":
            if self.px4:
                value = struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
            else:
                value = int(round(msg.param_value))
        else:
            value = float(msg.param_value)
        self.params[name] = (kind, value)
        self._send_param(name)

    def _on_request_data_stream(self, msg) -> None:
        """Legacy ArduPilot stream request: MAV_DATA_STREAM_ALL (0) at req_message_rate."""
        if not self._for_me(msg.target_system, msg.target_component):
            return
        hz = float(msg.req_message_rate) if msg.start_stop else 0.0
        for name in self.streams:
            if name in ("ALTITUDE", "SYSTEM_TIME", "ATTITUDE_QUATERNION", "HEARTBEAT"):
                continue
            self._set_interval(name, 1.0 / hz if hz > 0 else 0.0)

    # ------------------------------------------------------------------ commands
    def _command(self, msg, command: int, p: tuple, frame: int | None) -> None:
        d = self.dialect
        R = d
        handler = {
            d.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            d.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            d.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            d.MAV_CMD_NAV_LAND: self._cmd_land,
            d.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            d.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            d.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            d.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            d.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
            d.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            d.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
        }.get(command)
        if handler is None:
            self._ack(msg, command, R.MAV_RESULT_UNSUPPORTED)
            return
        result, after = handler(p, frame)
        self._ack(msg, command, result)
        if after is not None:
            after()

    def _reject(self) -> int:
        """A refusal for a state that may pass: PX4 TEMPORARILY_REJECTED, ArduPilot FAILED."""
        d = self.dialect
        return d.MAV_RESULT_TEMPORARILY_REJECTED if self.px4 else d.MAV_RESULT_FAILED

    def _cmd_arm(self, p: tuple, frame):
        d = self.dialect
        force = abs(p[1] - FORCE_MAGIC) < 0.5
        if p[0] > 0.5:
            if self.armed:
                return d.MAV_RESULT_ACCEPTED, None
            reason = None
            if not self.ready:
                reason = "No valid position estimate" if self.px4 else \
                    "PreArm: Need Position Estimate"
            elif not self.landed:
                reason = "Vehicle not landed"
            elif self.battery <= (self._p("BAT_EMERGEN_THR") if self.px4 else 0.05):
                reason = "Battery too low"
            elif self.px4 and self.mode not in ("HOLD", "TAKEOFF", "OFFBOARD"):
                reason = f"{self.mode} mode not armable"
            elif self.px4 and self.mode == "OFFBOARD" and not self.offboard_stream_ok():
                reason = "Offboard signal lost"
            elif not self.px4 and self.mode in ("RTL", "LAND", "AUTO"):
                reason = "Mode not armable"
            if reason is not None and not force:
                self._statustext(3, ("Arming denied: " if self.px4 else "Arm: ") + reason)
                return self._reject(), None
            return d.MAV_RESULT_ACCEPTED, self._arm
        if not self.armed:
            return d.MAV_RESULT_ACCEPTED, None
        if not self.landed and not force:
            self._statustext(3, "Disarming denied: not landed")
            return self._reject(), None
        return d.MAV_RESULT_ACCEPTED, lambda: self._disarm("external command")

    def _cmd_set_mode(self, p: tuple, frame):
        d = self.dialect
        if not int(p[0]) & d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return d.MAV_RESULT_DENIED, None
        if self.px4:
            return self._request_mode_px4(int(p[1]), int(p[2])), None
        return self._request_mode_ap(int(p[1])), None

    def _request_mode_px4(self, main: int, sub: int) -> int:
        d = self.dialect
        name = px4_mode_from_main_sub(main, sub)
        if name is None:
            return d.MAV_RESULT_DENIED
        if name in ("MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED"):
            self._statustext(4, f"{name} not available: no RC")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        if name in ("MISSION", "READY"):
            self._statustext(4, f"{name} not available")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        if name != "LAND" and not self.ready:
            self._statustext(4, f"{name} not available: no position estimate")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        if name == "OFFBOARD" and not self.offboard_stream_ok():
            self._statustext(4, "Offboard not available: no setpoint stream")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        if name == "TAKEOFF":
            self._start_takeoff(self._p("MIS_TAKEOFF_ALT"))
            return d.MAV_RESULT_ACCEPTED
        self._set_mode(name)
        return d.MAV_RESULT_ACCEPTED

    _AP_ACCEPTED = ("STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "RTL", "LAND", "POSHOLD",
                    "BRAKE")

    def _request_mode_ap(self, number: int) -> int:
        d = self.dialect
        name = next((k for k, v in AP_MODES.items() if v == number), None)
        if name is None or name not in self._AP_ACCEPTED:
            return d.MAV_RESULT_FAILED
        needs_pos = name in ("GUIDED", "LOITER", "RTL", "POSHOLD", "BRAKE")
        if needs_pos and not self.ready:
            self._statustext(4, f"Flight mode change failed: {name} needs position")
            return d.MAV_RESULT_FAILED
        self._set_mode(name)
        return d.MAV_RESULT_ACCEPTED

    def _start_takeoff(self, rel_alt: float) -> None:
        """PX4 TAKEOFF mode to ``rel_alt`` above home."""
        self._set_mode("TAKEOFF")
        x, y, _, yaw = self.hold_point
        self.takeoff_target_z = min(-abs(rel_alt), self.quad.state.z if not self.landed else 0)
        self._ramp_z = min(self.quad.state.z, 0.0)
        self.hold_point = (x, y, self.takeoff_target_z, yaw)

    def _cmd_takeoff(self, p: tuple, frame):
        d = self.dialect
        alt = p[6]
        if self.px4:
            if not self.ready:
                return d.MAV_RESULT_TEMPORARILY_REJECTED, None
            if frame in (d.MAV_FRAME_GLOBAL_RELATIVE_ALT, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                rel = alt
            else:
                rel = alt - self.proj.alt0_m if math.isfinite(alt) else NAN
            if not math.isfinite(rel) or rel < 1.0:
                rel = self._p("MIS_TAKEOFF_ALT")
            return d.MAV_RESULT_ACCEPTED, lambda: self._start_takeoff(rel)
        # ArduPilot: GUIDED, armed, on the ground; param7 is the altitude above home
        if self.mode != "GUIDED" or not self.armed or not self.landed:
            self._statustext(4, "Takeoff failed: needs armed, landed, GUIDED")
            return d.MAV_RESULT_FAILED, None
        rel = alt if math.isfinite(alt) and alt > 0 else 1.0

        def go() -> None:
            self.ap_guided_takeoff = True
            self._capture_hold()
            self.takeoff_target_z = -rel
            self._ramp_z = 0.0
            x, y, _, yaw = self.hold_point
            self.hold_point = (x, y, -rel, yaw)

        return d.MAV_RESULT_ACCEPTED, go

    def _cmd_land(self, p: tuple, frame):
        d = self.dialect
        return d.MAV_RESULT_ACCEPTED, lambda: self._set_mode("LAND")

    def _cmd_rtl(self, p: tuple, frame):
        d = self.dialect
        if not self.ready:
            return self._reject(), None
        return d.MAV_RESULT_ACCEPTED, lambda: self._set_mode("RTL")

    def _cmd_reposition(self, p: tuple, frame):
        """DO_REPOSITION (MAVSDK goto): hold at lat/lon/alt (NaN keeps the current value)."""
        d = self.dialect
        if not self.ready or not self.armed or self.landed:
            return self._reject(), None
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:
            lat, lon = lat * 1e-7, lon * 1e-7
        s = self.quad.state
        x, y = (s.x, s.y) if not (math.isfinite(lat) and math.isfinite(lon)) \
            else self.proj.project(lat, lon)
        if math.isfinite(alt):
            rel = frame in (d.MAV_FRAME_GLOBAL_RELATIVE_ALT, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            z = -alt if rel else self.proj.alt0_m - alt
        else:
            z = s.z

        def go() -> None:
            yaw = math.radians(p[3]) if math.isfinite(p[3]) else s.yaw
            if self.px4:
                self._set_mode("HOLD", capture=False)
                self.hold_point = (x, y, z, yaw)
            else:
                self._set_mode("GUIDED")
                self.ext_sp = Setpoint(x=x, y=y, z=z, yaw=yaw)
                self.sp_last = self.sim_time

        return d.MAV_RESULT_ACCEPTED, go

    def _cmd_change_speed(self, p: tuple, frame):
        d = self.dialect
        if p[1] > 0:
            if self.px4:
                self.params["MPC_XY_CRUISE"] = ("f", float(p[1]))
            else:
                self.params["WPNAV_SPEED"] = ("f", float(p[1]) * 100.0)
        return d.MAV_RESULT_ACCEPTED, None

    def _cmd_set_interval(self, p: tuple, frame):
        d = self.dialect
        name = self._names_by_id.get(int(p[0]))
        if name is None:
            log.info("sys %d cannot stream message id %d", self.cfg.sysid, int(p[0]))
            return d.MAV_RESULT_UNSUPPORTED, None
        interval_us = p[1]
        if interval_us < 0:
            interval = 0.0
        elif interval_us == 0:
            hz = self.default_rates[name] or DEFAULT_RATES_PX4.get(name, 1.0)
            interval = 1.0 / hz if hz > 0 else 0.0
        else:
            interval = interval_us * 1e-6
        self._set_interval(name, interval)
        return d.MAV_RESULT_ACCEPTED, None

    def _set_interval(self, name: str, interval: float) -> None:
        st = self.streams[name]
        st[0] = interval
        st[1] = self.sim_time
        self._next_tel_due = self.sim_time

    def _cmd_get_interval(self, p: tuple, frame):
        d = self.dialect
        name = self._names_by_id.get(int(p[0]))
        if name is None:
            return d.MAV_RESULT_UNSUPPORTED, None
        interval = self.streams[name][0]
        us = int(interval * 1e6) if interval > 0 else -1

        def reply() -> None:
            self._send(self.mav.message_interval_encode(int(p[0]), us))

        return d.MAV_RESULT_ACCEPTED, reply

    def _cmd_request_message(self, p: tuple, frame):
        d = self.dialect
        msg_id = int(p[0])
        if msg_id == d.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return d.MAV_RESULT_ACCEPTED, self._send_autopilot_version
        name = self._names_by_id.get(msg_id)
        if name is None:
            return d.MAV_RESULT_UNSUPPORTED, None
        if name in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN", "LOCAL_POSITION_NED",
                    "GLOBAL_POSITION_INT") and not self.ready:
            return d.MAV_RESULT_FAILED, None
        return d.MAV_RESULT_ACCEPTED, lambda: self._send_named(name)

    def _cmd_capabilities(self, p: tuple, frame):
        return self.dialect.MAV_RESULT_ACCEPTED, self._send_autopilot_version

    def _cmd_get_home(self, p: tuple, frame):
        d = self.dialect
        if not self.ready:
            return d.MAV_RESULT_FAILED, None
        return d.MAV_RESULT_ACCEPTED, lambda: self._send_named("HOME_POSITION")

    _HANDLERS: dict[str, Callable] = {}

    # ------------------------------------------------------------------ outgoing
    def _send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        mid = msg.get_msgId()
        self.sent_counts[mid] = self.sent_counts.get(mid, 0) + 1
        self.transmit(buf)

    def _ack(self, msg, command: int, result: int) -> None:
        self._send(self.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _statustext(self, severity: int, text: str) -> None:
        if self.crashed:
            return
        self._send(self.mav.statustext_encode(severity, text[:50].encode()))

    def _p(self, name: str) -> float:
        return self.params[name][1]

    def _send_param(self, name: str) -> None:
        d = self.dialect
        kind, value = self.params[name]
        if kind == "i":
            ptype = d.MAV_PARAM_TYPE_INT32
            if self.px4:
                wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            else:
                wire = float(value)
        else:
            ptype = d.MAV_PARAM_TYPE_REAL32
            wire = float(value)
        self._send(self.mav.param_value_encode(
            name.encode(), wire, ptype, len(self._param_names), self._param_names.index(name)))

    def _send_heartbeat(self) -> None:
        d = self.dialect
        base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode not in ("MANUAL", "STABILIZE"):
            base |= d.MAV_MODE_FLAG_STABILIZE_ENABLED | d.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode in ("HOLD", "TAKEOFF", "LAND", "RTL", "MISSION"):
            base |= d.MAV_MODE_FLAG_AUTO_ENABLED
        if self.armed:
            base |= d.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafe is not None and self.armed:
            state = d.MAV_STATE_CRITICAL
        elif self.armed:
            state = d.MAV_STATE_ACTIVE
        else:
            state = d.MAV_STATE_STANDBY
        ap = d.MAV_AUTOPILOT_PX4 if self.px4 else d.MAV_AUTOPILOT_ARDUPILOTMEGA
        self._send(self.mav.heartbeat_encode(
            d.MAV_TYPE_QUADROTOR, ap, base, custom_mode(self.cfg.autopilot, self.mode), state))

    def _send_autopilot_version(self) -> None:
        d = self.dialect
        caps = (d.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        if self.px4:
            caps |= d.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 official
        else:
            caps |= d.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (5 << 16) | (0 << 8) | 255
        self._send(self.mav.autopilot_version_encode(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x5E7_0000 + self.cfg.sysid))

    def _telemetry(self, t: float) -> None:
        nxt = math.inf
        for name, st in self.streams.items():
            interval = st[0]
            if interval <= 0.0:
                continue
            if t >= st[1]:
                self._send_named(name)
                st[1] += interval
                if st[1] <= t:
                    st[1] = t + interval
            if st[1] < nxt:
                nxt = st[1]
        self._next_tel_due = nxt

    def _send_named(self, name: str) -> None:
        m = self.mav
        s = self.quad.state
        tb = int(self.sim_time * 1000.0) & 0xFFFFFFFF
        tus = int(self.sim_time * 1e6)
        p = self.proj
        if name == "LOCAL_POSITION_NED":
            if self.ready:
                self._send(m.local_position_ned_encode(tb, s.x, s.y, s.z, s.vx, s.vy, s.vz))
        elif name == "ATTITUDE":
            self._send(m.attitude_encode(tb, s.roll, s.pitch, s.yaw, s.roll_rate,
                                         s.pitch_rate, s.yaw_rate))
        elif name == "ATTITUDE_QUATERNION":
            q = _euler_to_quat(s.roll, s.pitch, s.yaw)
            self._send(m.attitude_quaternion_encode(tb, *q, s.roll_rate, s.pitch_rate,
                                                    s.yaw_rate))
        elif name == "GLOBAL_POSITION_INT":
            if self.ready:
                lat, lon, alt = p.reproject(s.x, s.y, s.z)
                hdg = int(math.degrees(s.yaw) % 360.0 * 100.0) % 36000
                self._send(m.global_position_int_encode(
                    tb, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                    int(round(-s.z * 1000)), _i16(s.vx * 100), _i16(s.vy * 100),
                    _i16(s.vz * 100), hdg))
        elif name == "GPS_RAW_INT":
            if self.ready:
                lat, lon, alt = p.reproject(s.x, s.y, s.z)
                vel = math.hypot(s.vx, s.vy)
                cog = int(math.degrees(math.atan2(s.vy, s.vx)) % 360.0 * 100.0) % 36000
                self._send(m.gps_raw_int_encode(
                    tus, 3, int(round(lat * 1e7)), int(round(lon * 1e7)),
                    int(round(alt * 1000)), 80, 120, int(vel * 100), cog, 14,
                    int(round(alt * 1000)), 500, 800, 200, 0, 0))
            else:
                self._send(m.gps_raw_int_encode(tus, 1, 0, 0, 0, 9999, 9999, 0, 0, 3))
        elif name == "HOME_POSITION":
            if self.ready:
                lat0, lon0, alt0 = self.cfg.home
                self._send(m.home_position_encode(
                    int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(round(alt0 * 1000)),
                    0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, tus))
        elif name == "GPS_GLOBAL_ORIGIN":
            if self.ready:
                lat0, lon0, alt0 = self.cfg.home
                self._send(m.gps_global_origin_encode(
                    int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(round(alt0 * 1000)),
                    tus))
        elif name == "SYS_STATUS":
            self._send_sys_status()
        elif name == "BATTERY_STATUS":
            self._send_battery_status()
        elif name == "EXTENDED_SYS_STATE":
            self._send(m.extended_sys_state_encode(0, self.landed_state()))
        elif name == "POSITION_TARGET_LOCAL_NED":
            sp = self.active_sp
            if sp is not None and self.ready:
                mask = 0
                vals = []
                for i, v in enumerate((sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz,
                                       sp.afx, sp.afy, sp.afz)):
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
                self._send(m.position_target_local_ned_encode(
                    tb, self.dialect.MAV_FRAME_LOCAL_NED, mask, *vals, yaw, yr))
        elif name == "VFR_HUD":
            self._send(m.vfr_hud_encode(
                math.hypot(s.vx, s.vy), math.hypot(s.vx, s.vy),
                int(math.degrees(s.yaw) % 360.0), int(s.thrust * 100), self.cfg.home[2] - s.z,
                -s.vz))
        elif name == "ALTITUDE":
            amsl = self.cfg.home[2] - s.z
            self._send(m.altitude_encode(tus, amsl, amsl, -s.z, -s.z, -s.z, float("nan")))
        elif name == "SYSTEM_TIME":
            self._send(m.system_time_encode(0, tb))
        elif name == "HEARTBEAT":
            self._send_heartbeat()
        elif name == "EKF_STATUS_REPORT":
            flags = 1 | 4 | 32 | 128 | (0 if self.ready else 1024)
            if self.ready:
                flags = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 256 | 512
            self._send(m.ekf_status_report_encode(flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0))
        elif name == "ESTIMATOR_STATUS":
            flags = 1 | 4 | 32 | 128  # attitude, vertical velocity and position, const pos
            if self.ready:
                flags = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 256 | 512
            self._send(m.estimator_status_encode(tus, flags, 0.1, 0.1, 0.1, 0.1, 0.1, 0.0,
                                                 0.5, 0.8))

    def landed_state(self) -> int:
        d = self.dialect
        if self.landed:
            return d.MAV_LANDED_STATE_ON_GROUND
        if self.mode == "TAKEOFF" or self.ap_guided_takeoff:
            return d.MAV_LANDED_STATE_TAKEOFF
        if self.mode == "LAND" or (self.mode == "RTL" and self.rtl_stage == "descend"):
            return d.MAV_LANDED_STATE_LANDING
        return d.MAV_LANDED_STATE_IN_AIR

    def _send_sys_status(self) -> None:
        sensors = _S_GYRO | _S_ACC | _S_MAG | _S_BARO | _S_GPS | _S_AHRS | _S_BATT
        ctrl = _S_RATE | _S_ATT | _S_YAW | _S_ALT | _S_XY
        present = sensors | ctrl | _S_MOT | _S_PREARM
        enabled = sensors | ctrl | _S_PREARM | (_S_MOT if self.armed else 0)
        health = _S_GYRO | _S_ACC | _S_MAG | _S_BARO | _S_AHRS | _S_RATE | _S_ATT | _S_YAW \
            | _S_ALT | _S_MOT
        if self.ready:
            health |= _S_GPS | _S_XY
        low = self._p("BAT_LOW_THR") if self.px4 else 0.15
        if self.battery > low:
            health |= _S_BATT
        if self.ready and (self.armed or self.landed) and self.battery > low:
            health |= _S_PREARM
        self._send(self.mav.sys_status_encode(
            present, enabled, health, 250, int(self._voltage() * 1000),
            int(self.current_a * 100), int(round(self.battery * 100)), 0, 0, 0, 0, 0, 0))

    def _voltage(self) -> float:
        """4S LiPo: 14.0 V empty .. 16.8 V full, minus I R (R = 0.02 ohm)."""
        return 14.0 + 2.8 * self.battery - 0.02 * self.current_a

    def _send_battery_status(self) -> None:
        d = self.dialect
        pct = self.battery
        low = self._p("BAT_LOW_THR") if self.px4 else 0.15
        emerg = self._p("BAT_EMERGEN_THR") if self.px4 else 0.05
        if pct <= emerg:
            state = d.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        elif pct <= low:
            state = d.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            state = d.MAV_BATTERY_CHARGE_STATE_OK
        cells = [int(self._voltage() * 1000)] + [65535] * 9
        remaining_s = int(pct * self.cfg.quad.battery_mah / 1000.0 * 3600.0
                          / max(self.current_a, 0.1))
        self._send(self.mav.battery_status_encode(
            0, d.MAV_BATTERY_FUNCTION_ALL, d.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            int(self.current_a * 100), int(self.consumed_mah), -1, int(round(pct * 100)),
            remaining_s, state))

    # ------------------------------------------------------------------ introspection
    def position_ned(self) -> tuple[float, float, float]:
        s = self.quad.state
        return s.x, s.y, s.z


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


Autopilot._HANDLERS = {
    "HEARTBEAT": Autopilot._on_heartbeat,
    "COMMAND_LONG": Autopilot._on_command_long,
    "COMMAND_INT": Autopilot._on_command_int,
    "SET_MODE": Autopilot._on_set_mode,
    "TIMESYNC": Autopilot._on_timesync,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": Autopilot._on_set_position_target_global_int,
    "PARAM_REQUEST_READ": Autopilot._on_param_request_read,
    "PARAM_REQUEST_LIST": Autopilot._on_param_request_list,
    "PARAM_SET": Autopilot._on_param_set,
    "REQUEST_DATA_STREAM": Autopilot._on_request_data_stream,
}

__all__ = ["Autopilot", "AutopilotConfig", "GRAVITY", "PX4_MODES", "AP_MODES", "PHYSICS_HZ"]
