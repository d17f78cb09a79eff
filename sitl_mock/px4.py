"""The PX4 flavour: Commander/Navigator modes, PX4's failsafes and its wire quirks.

Modes (``custom_mode = main << 16 | sub << 24``): boots in Hold (AUTO.LOITER); Takeoff, Land,
Return (RTL) and Hold fly jerk-limited trajectories with MPC_XY_CRUISE / MPC_ACC_HOR /
MPC_JERK_AUTO and MPC_Z_V_AUTO_UP/DN, MPC_ACC_UP_MAX/DOWN_MAX; Offboard hands the setpoint
stream unshaped to the position controller (:mod:`sitl_mock.controller`), which clips the
velocity setpoint to MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN.

Failsafes, as PX4's commander (``commander/failsafe/failsafe.cpp``):

* offboard loss: no setpoint for COM_OF_LOSS_T → the mode fallback COM_OBL_RC_ACT at once
  (it cannot be deferred): 0 Position (default; without RC sticks the mock holds position and
  descends at MPC_LAND_SPEED, the "slow descent" real PX4 showed), 1 Altitude (same),
  2 Stabilized (same), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm;
* GCS link loss (NAV_DLL_ACT, default 0 = disabled) after COM_DL_LOSS_T: Hold for
  COM_FAIL_ACT_T, then Hold / Return / Land / Terminate / Disarm; not while landing;
* battery (COM_LOW_BAT_ACT, default 0 = warn only): at BAT_CRIT_THR Return (3) or Land (2), at
  BAT_EMERGEN_THR Land;
* geofence (GF_ACTION, default 2 = Hold): the breach (outside the uploaded inclusion polygon,
  above GF_MAX_VER_DIST or beyond GF_MAX_HOR_DIST from home; GF_PREDICT is 0 by default so the
  breach is detected when crossed) switches to Hold at the stopping point, Return, Land, or
  terminates; it applies in every mode, Offboard included. The STATUSTEXT is PX4's
  "Failsafe activated".

Wire quirks of real PX4 reproduced (each can be turned off, see :mod:`sitl_mock.config`):
HEARTBEAT fixed at 1 Hz (SET_MESSAGE_INTERVAL for it is FAILED), the position estimate wanders
and drifts after landing, and after an auto-disarm that ends an offboard flight the heartbeat
reports OFFBOARD again.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from sitl_mock.config import OFFBOARD_LOSS_ACTIONS
from sitl_mock.controller import NAN, AttitudeCommand, PositionController, Setpoint
from sitl_mock.core import Autopilot
from sitl_mock.estimator import EstimatedState
from sitl_mock.fence import PX4_TIMING
from sitl_mock.health import px4_estimator_flags, px4_sys_status
from sitl_mock.modes import px4_custom_mode, px4_mode_from_main_sub
from sitl_mock.params import ParamSpec, px4_specs
from sitl_mock.physics import wrap_pi
from sitl_mock.px4_safety import PX4SafetyMixin
from sitl_mock.shaping import Shaper1D, Shaper2D, sqrt_controller

log = logging.getLogger("sitl_mock.px4")

# default telemetry rates in Hz (PX4's "normal" mavlink mode on a UDP link)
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
    # SIH's downward rangefinder (Sih::send_dist_snsr): the true height, ~10 Hz on the link
    "DISTANCE_SENSOR": 10.0,
    "HEARTBEAT": 1.0,
}
_AUTO_MODES = ("HOLD", "TAKEOFF", "LAND", "RTL", "MISSION")
_FALLBACK_DESCEND = ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED")


class AutoTrajectory:
    """PX4's automatic-mode trajectory: a jerk-limited desired state moved to a goal."""

    def __init__(self) -> None:
        self.xy = Shaper2D()
        self.z = Shaper1D()
        self.yaw = NAN
        self.yaw_rate = 0.0

    def reset(self, e: EstimatedState) -> None:
        self.xy.reset(e.x, e.y, e.vx, e.vy)
        self.z.reset(e.z, e.vz)
        self.yaw, self.yaw_rate = e.yaw, 0.0

    def heading(self, ap: PX4Autopilot, yaw: float) -> float:
        """The heading setpoint moved towards ``yaw`` within MPC_YAWRAUTO_MAX and
        MPC_YAWRAUTO_ACC (FlightTaskAuto's heading smoothing, approximated by an
        acceleration-limited square-root controller); ``self.yaw_rate`` is its rate."""
        if yaw != yaw:
            return yaw
        if self.yaw != self.yaw:
            self.yaw = yaw
        dt = ap.dt
        r_max = math.radians(ap.p("MPC_YAWRAUTO_MAX"))
        acc = math.radians(ap.p("MPC_YAWRAUTO_ACC"))
        want = sqrt_controller(wrap_pi(yaw - self.yaw), 2.0, acc, dt)
        want = max(-r_max, min(r_max, want))
        self.yaw_rate = max(self.yaw_rate - acc * dt, min(self.yaw_rate + acc * dt, want))
        self.yaw = wrap_pi(self.yaw + self.yaw_rate * dt)
        return self.yaw

    def step(self, ap: PX4Autopilot, x: float, y: float, z: float, vz: float, yaw: float,
             v_xy: float | None = None, v_up: float | None = None) -> Setpoint:
        """Setpoint towards (x, y, z); ``z`` NaN: vertical velocity ``vz`` instead."""
        p = ap.p
        dt = ap.dt
        self.xy.advance(dt)
        self.z.advance(dt)
        a_xy = max(p("MPC_ACC_HOR"), 0.1)
        jerk = max(p("MPC_JERK_AUTO"), 0.1)
        self.xy.shape_pos(x, y, 0.0, 0.0, 0.0, 0.0, v_xy or p("MPC_XY_CRUISE"), a_xy, jerk, dt)
        a_up, a_dn = max(p("MPC_ACC_UP_MAX"), 0.1), max(p("MPC_ACC_DOWN_MAX"), 0.1)
        up = v_up if v_up is not None else p("MPC_Z_V_AUTO_UP")
        yaw = self.heading(ap, yaw)
        yr = self.yaw_rate if yaw == yaw else NAN
        if z == z:
            self.z.shape_pos(z, 0.0, 0.0, up, p("MPC_Z_V_AUTO_DN"), a_up, a_dn, jerk, dt)
            return Setpoint(self.xy.px, self.xy.py, self.z.p, self.xy.vx, self.xy.vy, self.z.v,
                            self.xy.ax, self.xy.ay, self.z.a, yaw, yr)
        self.z.shape_vel(vz, 0.0, a_up, a_dn, jerk, dt)
        return Setpoint(self.xy.px, self.xy.py, NAN, self.xy.vx, self.xy.vy, self.z.v,
                        self.xy.ax, self.xy.ay, NAN, yaw, yr)


class PX4Autopilot(PX4SafetyMixin, Autopilot):
    """A PX4-like multicopter."""

    flavour = "px4"
    mission_timing = PX4_TIMING
    initial_mode = "HOLD"
    bytewise_params = True
    default_rates = DEFAULT_RATES_PX4

    def __init__(self, cfg, transmit, conditions=None, setpoint_hook=None) -> None:
        self.ctrl = PositionController()
        self.auto = AutoTrajectory()
        self._auto_fresh = True
        self._offboard_flight = False
        self._dll_hold_since: float | None = None
        self._bat_crit_done = self._bat_emerg_done = self._bat_low_done = False
        self._tko_state = "disarmed"  # Takeoff.cpp: disarmed spoolup ready rampup flight
        self._tko_progress = 0.0
        self._of_lost_since: float | None = None
        super().__init__(cfg, transmit, conditions, setpoint_hook)
        if cfg.offboard_loss_action is not None and "COM_OBL_RC_ACT" not in cfg.params:
            self.params.set("COM_OBL_RC_ACT", OFFBOARD_LOSS_ACTIONS[cfg.offboard_loss_action])

    @classmethod
    def param_specs(cls, sysid: int) -> list[ParamSpec]:
        return px4_specs(sysid)

    def apply_params(self) -> None:
        self.ctrl.apply_px4_params(self.p)
        if self.cfg.feature("yaw_torque"):
            self.quad.set_yaw_loop(*sih_yaw_loop(self.p, self.quad.params.hover_thrust))


    # ------------------------------------------------------------------ wire
    def heartbeat_custom_mode(self) -> int:
        return px4_custom_mode(self.mode)

    def base_mode(self) -> int:
        base = super().base_mode()
        if self.mode in _AUTO_MODES:
            base |= self.dialect.MAV_MODE_FLAG_AUTO_ENABLED
        return base

    def capabilities(self) -> int:
        return super().capabilities() | self.dialect.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE

    def version(self) -> int:
        return (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 official

    def interval_refusal(self, name: str | None, msg_id: int) -> int | None:
        if name == "HEARTBEAT" and self.cfg.feature("fixed_heartbeat"):
            # PX4 streams HEARTBEAT itself at 1 Hz and refuses to change it (issue 15)
            return self.dialect.MAV_RESULT_FAILED
        return super().interval_refusal(name, msg_id)

    def send_flavour_message(self, name: str, tb: int, tus: int) -> None:
        if name == "DISTANCE_SENSOR":
            # SIH: current_distance = −z_true / cos(tilt) (its flat ground at the origin's
            # altitude), UINT16_MAX beyond the 100 m maximum; cm on the link
            s = self.quad.state
            tilt = max(math.cos(s.roll) * math.cos(s.pitch), 1e-3)
            cm = -s.z / tilt * 100.0
            cm = 65535 if cm > 10000 else int(round(max(cm, 0.0)))
            self.send(self.mav.distance_sensor_encode(tb, 0, 10000, cm, 0, 0, 25, 0))
        elif name == "ESTIMATOR_STATUS":
            flags = self.estimator_flags()
            bad = self.estimate_bad
            self.send(self.mav.estimator_status_encode(
                tus, flags, 0.1, 1.5 if bad else 0.1, 1.5 if bad else 0.1, 0.1, 0.1, 0.0,
                0.5, 0.8))

    def estimator_flags(self) -> int:
        return px4_estimator_flags(self)  # const-pos mode at rest, as EKF2

    def sys_status_bits(self) -> tuple[int, int, int]:
        return px4_sys_status(self)

    def prearm_ok(self) -> bool:
        """Arming possible in the current mode (PX4 ``can_arm_mode_flags``); while armed the
        same checks without the ones about being on the ground."""
        if self.armed:
            return self.ready and not self.estimate_bad and \
                self.battery > self.p("BAT_EMERGEN_THR") and not self.fence_breaches
        return self.arm_refusal() is None

    def on_ready(self) -> None:
        self.statustext(6, "[ekf2] position estimate valid, home set")
        self.send_named("HOME_POSITION")
        self.send_named("GPS_GLOBAL_ORIGIN")

    def battery_thresholds(self) -> tuple[float, float]:
        return self.p("BAT_LOW_THR"), self.p("BAT_EMERGEN_THR")

    # ------------------------------------------------------------------ modes
    def request_mode(self, params: tuple, custom_mode: int | None) -> tuple[int, int]:
        d = self.dialect
        if custom_mode is not None:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        else:
            main, sub = int(params[1]), int(params[2])
        return self._request_mode(main, sub), d.MAV_CMD_DO_SET_MODE

    def _request_mode(self, main: int, sub: int) -> int:
        d = self.dialect
        name = px4_mode_from_main_sub(main, sub)
        if name is None:
            return d.MAV_RESULT_DENIED
        if name in ("MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED"):
            self.statustext(4, f"{name} not available: no RC")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        if name in ("MISSION", "READY"):
            self.statustext(4, f"{name} not available")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        if name != "LAND" and (not self.ready or self.estimate_bad):
            self.statustext(4, f"{name} not available: no position estimate")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        if name == "OFFBOARD" and not self.offboard_stream_ok():
            self.statustext(4, "Offboard not available: no setpoint stream")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        if name == "TAKEOFF":
            self.start_takeoff(self.p("MIS_TAKEOFF_ALT"))
            return d.MAV_RESULT_ACCEPTED
        if name == "HOLD":
            self._enter_hold()
            return d.MAV_RESULT_ACCEPTED
        self.set_mode(name)
        return d.MAV_RESULT_ACCEPTED

    def on_mode_change(self, old: str, new: str, reason: str) -> None:
        if new in _AUTO_MODES or new in _FALLBACK_DESCEND:
            self._auto_fresh = True
        if new != "HOLD":
            self._dll_hold_since = None if reason != "gcs" else self._dll_hold_since
        if new == "OFFBOARD" and self.armed:
            self._offboard_flight = True

    def _enter_hold(self, reason: str = "") -> None:
        """Hold at the stopping point (PX4 navigator ``calculate_breaking_stop``)."""
        e = self.est
        self.set_mode("HOLD", reason, capture=False)
        a = max(self.p("MPC_ACC_HOR"), 0.1)
        v = math.hypot(e.vx, e.vy)
        k = v / (2.0 * a)
        z = e.z if not self.landed else self.ground_z()
        self.hold_point = (e.x + e.vx * k, e.y + e.vy * k, z, e.yaw)

    def start_takeoff(self, rel_alt: float) -> None:
        """PX4 TAKEOFF mode to ``rel_alt`` above home."""
        self.set_mode("TAKEOFF")
        x, y, _, yaw = self.hold_point
        self.takeoff_target_z = min(-abs(rel_alt), self.est.z if not self.landed else 0.0)
        self.hold_point = (x, y, self.takeoff_target_z, yaw)

    def behaviour_setpoint(self, t: float) -> Setpoint | None:
        mode = self.mode
        e = self.est
        if mode == "OFFBOARD":
            if self.ext_sp is None:
                return self.hold_sp()
            if self.armed and not self.landed:
                self._offboard_flight = True
            return self.ext_sp
        if self._auto_fresh or self.landed:
            self.auto.reset(e)
            self._auto_fresh = False
        x, y, z, yaw = self.hold_point
        if mode == "TAKEOFF":
            sp = self.auto.step(self, x, y, self.takeoff_target_z, 0.0, yaw,
                                v_up=self.p("MPC_TKO_SPEED"))
            if e.z <= self.takeoff_target_z + 0.15 and abs(e.vz) < 0.3 and not self.landed:
                self.hold_point = (x, y, self.takeoff_target_z, yaw)
                self.set_mode("HOLD", "takeoff complete", capture=False)
            return sp
        if mode == "LAND" or mode in _FALLBACK_DESCEND:
            speed = self.p("MPC_LAND_SPEED") if mode != "LAND" else self._land_speed()
            return self.auto.step(self, x, y, NAN, speed, yaw)
        if mode == "RTL":
            return self._rtl_sp(e)
        return self.auto.step(self, x, y, z, 0.0, yaw)

    def _land_speed(self) -> float:
        alt = -self.est.z
        slow, fast = self.p("MPC_LAND_SPEED"), self.p("MPC_Z_V_AUTO_DN")
        a1, a2 = self.p("MPC_LAND_ALT1"), self.p("MPC_LAND_ALT2")
        if alt <= a2:
            return slow
        if alt >= a1 or a1 <= a2:
            return fast
        return slow + (fast - slow) * (alt - a2) / (a1 - a2)

    def _rtl_sp(self, e) -> Setpoint:
        x, y, z, yaw = self.hold_point
        if self.rtl_stage == "climb":
            zt = min(z, -self.p("RTL_RETURN_ALT"))
            if e.z <= zt + 0.3:
                self.rtl_stage = "return"
                self.hold_point = (x, y, zt, yaw)
            return self.auto.step(self, x, y, zt, 0.0, yaw)
        if self.rtl_stage == "return":
            sp = self.auto.step(self, 0.0, 0.0, z, 0.0, yaw)
            if math.hypot(e.x, e.y) < 0.5 and math.hypot(e.vx, e.vy) < 0.3:
                self.rtl_stage = "descend"
                self.hold_point = (0.0, 0.0, z, yaw)
            return sp
        return self.auto.step(self, x, y, NAN, self._land_speed(), yaw)

    def _update_takeoff_state(self, want_takeoff: bool) -> None:
        """PX4 ``TakeoffHandling::updateTakeoffState`` (spool-up, then a velocity ramp)."""
        st = self._tko_state
        if not self.armed:
            self._tko_state = "disarmed"
            return
        if st == "disarmed":
            st = "spoolup"
        if st == "spoolup" and self.sim_time - self.armed_at >= self.p("COM_SPOOLUP_TIME"):
            st = "ready"
        if st == "ready" and want_takeoff:
            st, self._tko_progress = "rampup", 0.0
        if st == "rampup" and self._tko_progress >= 1.0:
            st = "flight"
        if st == "flight" and self.landed:
            st = "ready"
        self._tko_state = st

    def control(self, sp: Setpoint, s: EstimatedState) -> AttitudeCommand:
        self._update_takeoff_state(True)
        p = self.ctrl.params
        if self._tko_state == "rampup":
            # the upward velocity limit ramps from -g / MPC_Z_VEL_P_ACC to the takeoff speed
            # over MPC_TKO_RAMP_T (TakeoffHandling::updateRamp); no vertical acceleration ff
            ramp_t = self.p("MPC_TKO_RAMP_T")
            self._tko_progress = min(1.0, self._tko_progress + self.dt / ramp_t)
            desired = self.p("MPC_TKO_SPEED") if self.mode == "TAKEOFF" \
                else self.p("MPC_Z_VEL_MAX_UP")
            vz_init = -9.80665 / max(self.p("MPC_Z_VEL_P_ACC"), 0.01)
            p.z_vel_max_up = vz_init + self._tko_progress * (desired - vz_init)
            if sp.afz == sp.afz:
                sp = sp.copy()
                sp.afz = NAN
            cmd = self.ctrl.update(sp, s, self.dt)
            p.z_vel_max_up = self.p("MPC_Z_VEL_MAX_UP")
            return cmd
        return self.ctrl.update(sp, s, self.dt)

    def reset_control(self) -> None:
        self.ctrl.reset()
        self.ctrl.yaw_sp = NAN
        if self.armed:
            self._update_takeoff_state(False)
        else:
            self._tko_state = "disarmed"

    def wants_up(self, sp: Setpoint) -> bool:
        if self._tko_state in ("disarmed", "spoolup"):
            return False  # motors still spooling up: no thrust yet (COM_SPOOLUP_TIME)
        if self.takeoff_pending():
            return True
        e = self.est
        if sp.z == sp.z:
            # FlightTask::_checkTakeoff: a position setpoint 0.2 m above the estimate. The
            # post-landing drift (a landed EKF's height wandering off) is left out: it moves
            # the estimate, never the vehicle, so it does not lift a landed vehicle off to
            # a setpoint on the ground (it did, and then flew it back to its setpoint)
            return sp.z < e.z - self.est_err.bias[2] - 0.2
        if sp.vz == sp.vz:
            return sp.vz < -0.1
        if sp.afz == sp.afz:
            return sp.afz < -0.5
        return False

    def takeoff_pending(self) -> bool:
        return self.mode == "TAKEOFF"

    def accept_setpoint_mode(self) -> bool:
        return True  # PX4 takes setpoints any time (they feed the offboard stream check)

    # ------------------------------------------------------------------ commands
    def arm_refusal(self) -> str | None:
        if not self.ready:
            return "No valid position estimate"
        if self.estimate_bad:
            return "Preflight Fail: ekf2 not healthy"
        if not self.landed:
            return "Vehicle not landed"
        if self.battery <= self.p("BAT_EMERGEN_THR"):
            return "Battery too low"
        if self.mode not in ("HOLD", "TAKEOFF", "OFFBOARD"):
            return f"{self.mode} mode not armable"
        if self.mode == "OFFBOARD" and not self.offboard_stream_ok():
            return "Offboard signal lost"
        if self.fence_breaches:
            return "Vehicle outside geofence"
        return None

    def arm_text(self, reason: str) -> str:
        return "Arming denied: " + reason

    def on_arm(self) -> None:
        self._offboard_flight = self.mode == "OFFBOARD"
        self._bat_crit_done = self._bat_emerg_done = self._bat_low_done = False
        self._dll_hold_since = None
        self._auto_fresh = True
        self.statustext(6, "Armed by external command")

    def on_disarm_hook(self, reason: str) -> None:
        if reason.startswith("auto disarm") and self.flew_since_arming and \
                self._offboard_flight and self.cfg.feature("mode_after_disarm"):
            # real PX4 reports its user-intended mode again once the landing is done
            self.mode = "OFFBOARD"
        elif self.mode == "TAKEOFF":
            self.mode = "HOLD"

    def cmd_takeoff(self, p: tuple, frame: int | None) -> tuple[int, Callable | None]:
        d = self.dialect
        alt = p[6]
        if not self.ready:
            return d.MAV_RESULT_TEMPORARILY_REJECTED, None
        if frame in (d.MAV_FRAME_GLOBAL_RELATIVE_ALT, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            rel = alt
        else:
            rel = alt - self.proj.alt0_m if math.isfinite(alt) else NAN
        if not math.isfinite(rel) or rel < 1.0:
            rel = self.p("MIS_TAKEOFF_ALT")
        return d.MAV_RESULT_ACCEPTED, lambda: self.start_takeoff(rel)

    def cmd_rtl(self, p: tuple, frame):
        if not self.ready:
            return self.reject(), None
        return self.dialect.MAV_RESULT_ACCEPTED, lambda: self.set_mode("RTL")

    def cmd_reposition(self, p: tuple, frame):
        """DO_REPOSITION (MAVSDK goto): Hold at lat/lon/alt (NaN keeps the current value)."""
        d = self.dialect
        if not self.ready or not self.armed or self.landed:
            return self.reject(), None
        x, y, z = self.reposition_target(p, frame)
        e = self.est

        def go() -> None:
            yaw = math.radians(p[3]) if math.isfinite(p[3]) else e.yaw
            self.set_mode("HOLD", capture=False)
            self.hold_point = (x, y, z, yaw)

        return d.MAV_RESULT_ACCEPTED, go

    def cmd_change_speed(self, p: tuple, frame):
        if p[1] > 0:
            self.params.set("MPC_XY_CRUISE", float(p[1]))
        return self.dialect.MAV_RESULT_ACCEPTED, None

# PX4 main has no MAVLink signing: SETUP_SIGNING is not handled (dropped, the link stays unsigned)
PX4Autopilot._HANDLERS = {k: v for k, v in Autopilot._HANDLERS.items() if k != "SETUP_SIGNING"}


def sih_yaw_loop(get: Callable[[str], float], hover: float) -> tuple[float, float]:
    """(τ_r, ψ̈_max) of SIH's yaw (see :mod:`sitl_mock.physics`): τ_r =
    SIH_IZZ·CT·KM/(MC_YAWRATE_K·MC_YAWRATE_P·SIH_Q_MAX), ψ̈_max = 4·SIH_Q_MAX·min(u_h, 1 −
    u_h)/SIH_IZZ, with the SIH airframe's CA_ROTOR_CT·|CA_ROTORi_KM| = 6.5·0.05."""
    izz, q_max = max(get("SIH_IZZ"), 1e-6), get("SIH_Q_MAX")
    gain = get("MC_YAWRATE_K") * get("MC_YAWRATE_P") * q_max
    tau = izz * SIH_CT_KM / gain if gain > 0 else 1e3
    return min(max(tau, 0.01), 1e3), 4.0 * q_max * min(hover, 1.0 - hover) / izz


SIH_CT_KM = 6.5 * 0.05  # the SIH quad airframe's CA_ROTOR_CT · |CA_ROTORi_KM|
