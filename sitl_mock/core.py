"""What every flavour of mock autopilot shares: time, physics, estimate, telemetry, parameters,
the mission/fence protocol, signing, and the command and setpoint plumbing.

Transport-free: :meth:`Autopilot.handle` takes decoded MAVLink messages (and says whether it
accepted them), :meth:`Autopilot.step` advances simulated time by one physics step
(dt = 1/250 s) and everything the vehicle says goes out through ``transmit(bytes)``. The UDP/TCP
runner (:mod:`sitl_mock.runner`) adds the network, pacing, pinning and link faults.

The flavours (:mod:`sitl_mock.px4`, :mod:`sitl_mock.ardupilot`) implement modes, commands,
failsafes, the controller and their wire quirks; :func:`sitl_mock.autopilot.create_autopilot`
picks one. All times are simulated seconds since boot; ``time_boot_ms`` on the wire is that.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

from sitl_mock.config import AutopilotConfig
from sitl_mock.controller import NAN, AttitudeCommand, Setpoint
from sitl_mock.estimator import EstimatedState, EstimatorError
from sitl_mock.faults import FaultEvent, LinkConditions, WindModel
from sitl_mock.fence import (
    FENCE,
    LocalFence,
    MissionItem,
    MissionProtocol,
    ProtocolTiming,
    polygons_from_items,
)
from sitl_mock.geo import MapProjection
from sitl_mock.params import ParamError, ParamSpec, ParamTable
from sitl_mock.physics import Quadrotor, wrap_pi
from sitl_mock.signing import SigningState

log = logging.getLogger("sitl_mock.autopilot")

PHYSICS_HZ = 250.0
FENCE_CHECK_HZ = 10.0
FORCE_MAGIC = 21196  # param2 of COMPONENT_ARM_DISARM to force (PX4 and ArduPilot)

# MAV_SYS_STATUS_SENSOR bits
_S_GYRO, _S_ACC, _S_MAG, _S_BARO, _S_GPS = 1, 2, 4, 8, 32
_S_RATE, _S_ATT, _S_YAW, _S_ALT, _S_XY, _S_MOT = 1024, 2048, 4096, 8192, 16384, 32768
_S_GEOFENCE, _S_AHRS, _S_BATT, _S_PREARM = 1 << 20, 1 << 21, 1 << 25, 1 << 28


def load_dialect(autopilot: str):
    """pymavlink dialect module: common for PX4, ardupilotmega for ArduPilot."""
    if autopilot == "ardupilot":
        from pymavlink.dialects.v20 import ardupilotmega as dialect
    else:
        from pymavlink.dialects.v20 import common as dialect
    return dialect


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class Autopilot(ABC):
    """One multicopter; a flavour subclass supplies what differs between PX4 and ArduPilot."""

    flavour: ClassVar[str]
    mission_timing: ClassVar[ProtocolTiming]
    initial_mode: ClassVar[str]
    bytewise_params: ClassVar[bool]
    default_rates: ClassVar[dict[str, float]]

    def __init__(self, cfg: AutopilotConfig, transmit: Callable[[bytes], None],
                 conditions: LinkConditions | None = None,
                 setpoint_hook: Callable[[int, bool], None] | None = None) -> None:
        self.cfg = cfg
        self.dialect = load_dialect(self.flavour)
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
        assert cfg.quad is not None
        self.quad = Quadrotor(cfg.quad, self.dt)
        self.wind = WindModel(cfg.seed * 1000 + cfg.sysid)
        self.faults = cfg.faults
        self.est_err = EstimatorError(cfg.seed * 1000 + cfg.sysid,
                                      wander=cfg.feature("wander"),
                                      landing_drift=cfg.feature("landing_drift"))
        self.est = EstimatedState()
        self.estimate_bad = cfg.bad_estimate

        try:
            self.params = ParamTable(self.param_specs(cfg.sysid), self.bytewise_params,
                                     cfg.params)
        except ParamError as exc:
            raise ValueError(f"--param: {exc}") from None
        self.params.on_change(self._on_param_change)

        # telemetry streams: name -> [interval_s (0 = off), next_due]
        rates = dict(self.default_rates)
        for name, hz in cfg.rates.items():
            if name not in rates:
                raise ValueError(f"{self.flavour} cannot stream {name}")
            if not (hz >= 0 and math.isfinite(hz)):
                raise ValueError(f"rate of {name} must be >= 0 Hz, not {hz}")
            rates[name] = hz
        self.rates = rates
        self.streams: dict[str, list[float]] = {
            n: [1.0 / hz if hz > 0 else 0.0, 0.0] for n, hz in rates.items()}
        self._msg_ids = {n: getattr(d, f"MAVLINK_MSG_ID_{n}") for n in self.streams}
        self._names_by_id = {v: k for k, v in self._msg_ids.items()}
        self._next_tel_due = 0.0

        # commander state
        self.armed = False
        self.mode = self.initial_mode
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
        self.failsafe: str | None = None

        # setpoints
        self.ext_sp: Setpoint | None = None  # last accepted external setpoint
        self.ext_sp_type_mask = 0
        self.sp_last = -math.inf
        self.sp_stream_start = -math.inf
        self.hold_point = (0.0, 0.0, 0.0, 0.0)  # x, y, z, yaw (of the estimate)
        self.takeoff_target_z = 0.0
        self.rtl_stage = "climb"
        self.active_sp: Setpoint | None = None
        self.setpoints_refused = 0

        # ground station
        self.gcs_last_heartbeat: float | None = None
        self._gcs_loss_done = False
        self.sent_counts: dict[int, int] = {}

        # geofence
        self.mission = MissionProtocol(self.mission_timing, self._mission_send,
                                       self._on_mission_change)
        self.fence = LocalFence()
        self.fence_breaches: set[str] = set()
        self.fence_breach_count = 0
        self.fence_breach_time = 0.0
        self._next_fence_check = 0.0

        # signing (the key persists in the vehicle's state file, as ArduPilot's storage)
        self.signing = SigningState.load(cfg.state_file, cfg.signing_key, rtc=cfg.rtc)
        self._apply_signing()
        self.refused: dict[str, int] = {}

        self._apply_params_all()

    # ================================================================== flavour interface
    @classmethod
    @abstractmethod
    def param_specs(cls, sysid: int) -> list[ParamSpec]:
        ...

    @abstractmethod
    def behaviour_setpoint(self, t: float) -> Setpoint | None:
        """The setpoint of the current mode (None: no position control)."""

    @abstractmethod
    def control(self, sp: Setpoint, s: EstimatedState) -> AttitudeCommand:
        ...

    @abstractmethod
    def reset_control(self) -> None:
        ...

    @abstractmethod
    def failsafes(self, t: float) -> None:
        ...

    @abstractmethod
    def request_mode(self, params: tuple, custom_mode: int | None) -> tuple[int, int]:
        """A mode request: DO_SET_MODE ``params`` or (when ``custom_mode`` is given) a SET_MODE
        message; returns (MAV_RESULT, the command id to acknowledge)."""

    @abstractmethod
    def arm_refusal(self) -> str | None:
        """Why arming is refused now (None: armable)."""

    @abstractmethod
    def cmd_takeoff(self, p: tuple, frame: int | None) -> tuple[int, Callable | None]:
        ...

    @abstractmethod
    def accept_setpoint_mode(self) -> bool:
        """Whether external setpoints are taken in the current mode."""

    @abstractmethod
    def fence_limits(self) -> tuple[bool, float | None, float | None]:
        """(fence on, max altitude above home or None, max horizontal distance or None)."""

    @abstractmethod
    def on_fence_breach(self, new: set[str]) -> None:
        ...

    @abstractmethod
    def wants_up(self, sp: Setpoint) -> bool:
        ...

    @abstractmethod
    def takeoff_pending(self) -> bool:
        ...

    def heartbeat_custom_mode(self) -> int:
        raise NotImplementedError

    def extra_commands(self) -> dict[int, Callable]:
        return {}

    def apply_params(self) -> None:
        """Push parameter values into the controllers (after any change)."""
        return None

    def on_landed_hook(self) -> None:
        return None

    def on_disarm_hook(self, reason: str) -> None:
        return None

    def estimator_flags(self) -> int:
        return 0

    # ================================================================== time / physics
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
        if self.mission.busy:
            self.mission.update(t)
        if self.armed:
            self.failsafes(t)
        if t >= self._next_fence_check:
            self._next_fence_check = t + 1.0 / FENCE_CHECK_HZ
            self._check_fence()
        self._control_and_physics(t)
        self._battery()
        if not self.crashed and t >= self._next_tel_due:
            self._telemetry(t)

    def _control_and_physics(self, t: float) -> None:
        s = self.quad.state
        # the estimator error grows only while the airframe flies: on the ground (touched down
        # before the land detector has said so, or spooling up for a takeoff) the EKF sees the
        # vehicle at rest, so a wandering estimate does not make the controller chase it over
        # the ground (flight2: AUTO.LAND at 0.14 m, the estimate flew 1.4 m to the fence)
        self.est_err.step(self.dt, not self.landed, at_rest=s.on_ground)
        est = self.est.update(s, self.est_err if self.est_err.active else None)
        sp = self.behaviour_setpoint(t) if self.armed else None
        self.active_sp = sp
        if self.armed and self.landed and sp is not None and self.wants_up(sp):
            self.landed = False
            self.flew_since_arming = True
            self._near_ground_time = 0.0
            self.est_err.on_takeoff()
            log.debug("liftoff at %.2f", t)
        if not self.armed:
            cmd = (0.0, 0.0, 0.0, 0.0)
            self.reset_control()
        elif self.landed or sp is None:
            cmd = (0.0, 0.0, 0.0, 0.08)  # spinning at idle
            self.reset_control()
        else:
            c = self.control(sp, est)
            cmd = (c.roll, c.pitch, c.yaw_rate, c.thrust)
        if self.wind.active:
            wn, we, wd = self.wind.update(t, self.dt)
        else:
            wn = we = wd = 0.0
        self.quad.step(cmd[0], cmd[1], cmd[2], cmd[3], wn, we, wd)
        # land detector: near the ground, slow, not trying to climb, for 0.5 s
        if not self.landed:
            slow = abs(s.vz) < 0.25 and s.vx * s.vx + s.vy * s.vy < 0.09
            if s.z > -0.05 and slow and (sp is None or not self.wants_up(sp)):
                self._near_ground_time += self.dt
                if self._near_ground_time >= 0.5:
                    self._on_landed(t)
            else:
                self._near_ground_time = 0.0

    def _on_landed(self, t: float) -> None:
        self.landed = True
        self.landed_since = t
        self.reset_control()
        self.est_err.on_landed()
        self.on_landed_hook()
        log.info("sys %d landed at %.2f", self.cfg.sysid, t)

    # ================================================================== setpoint helpers
    def estimate(self) -> EstimatedState:
        return self.est

    def hold_sp(self) -> Setpoint:
        x, y, z, yaw = self.hold_point
        return Setpoint(x=x, y=y, z=z, vx=0.0, vy=0.0, vz=0.0, yaw=yaw)

    def capture_hold(self) -> None:
        e = self.est
        self.hold_point = (e.x, e.y, e.z if not self.landed else self.ground_z(), e.yaw)

    def ground_z(self) -> float:
        """Where the estimate puts the ground (its z while landed)."""
        return self.est.z if self.landed else 0.0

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
        elif ev.kind == "estimator_fail":
            self.estimate_bad = True
            self._estimate_restore_at = t + ev.duration

    def _battery(self) -> None:
        self.current_a = self.quad.current_a(self.armed)
        mah = self.current_a * self.dt / 3.6
        self.consumed_mah += mah
        assert self.cfg.quad is not None
        self.battery = max(0.0, self.battery - mah / self.cfg.quad.battery_mah)
        restore = getattr(self, "_estimate_restore_at", None)
        if restore is not None and self.sim_time >= restore:
            self.estimate_bad = self.cfg.bad_estimate
            self._estimate_restore_at = None

    # ================================================================== geofence
    def _on_mission_change(self, mission_type: int) -> None:
        if mission_type != FENCE:
            return
        shapes = polygons_from_items(self.mission.lists[FENCE])
        self.fence = LocalFence.from_shapes(shapes, self.proj.project)
        log.info("sys %d fence: %d polygon(s), %d circle(s)", self.cfg.sysid,
                 len(self.fence.polygons), len(self.fence.circles))

    def fence_breached_at(self, n: float, e: float, z: float) -> set[str]:
        """Which fences the point (local NED of the estimate) breaks: 'polygon', 'alt',
        'distance'."""
        on, alt_max, hor_max = self.fence_limits()
        out: set[str] = set()
        if not on:
            return out
        if not self.fence.empty and self.fence.breached(n, e):
            out.add("polygon")
        if alt_max is not None and -z > alt_max:
            out.add("alt")
        if hor_max is not None and math.hypot(n, e) > hor_max:
            out.add("distance")
        return out

    def _check_fence(self) -> None:
        e = self.est
        now = self.fence_breached_at(e.x, e.y, e.z) if self.ready else set()
        new = now - self.fence_breaches
        self.fence_breaches = now
        if new and self.armed and not self.landed:
            self.fence_breach_count += 1
            self.fence_breach_time = self.sim_time
            log.warning("sys %d fence breach: %s", self.cfg.sysid, ", ".join(sorted(new)))
            self.on_fence_breach(new)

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
            reason = self.signing.check(msg.get_msgbuf(), msg.get_msgId(),
                                        (msg.get_srcSystem(), msg.get_srcComponent()))
            if reason is not None:
                self.refused[reason] = self.refused.get(reason, 0) + 1
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                if self.signing.warn_once(src, reason):
                    log.warning("sys %d refused %s from %d/%d: %s (counting further ones)",
                                self.cfg.sysid, msg.get_type(), src[0], src[1], reason)
                return False
            if self.signing.timestamp > self.mav.signing.timestamp:
                self.mav.signing.timestamp = self.signing.timestamp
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

    def p(self, name: str) -> float:
        return self.params[name]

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

    _HANDLERS: ClassVar[dict[str, Callable]] = {}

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
                    int(round(-e.z * 1000)), _i16(e.vx * 100), _i16(e.vy * 100),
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
                self.send(m.home_position_encode(
                    int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(round(alt0 * 1000)),
                    0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, tus))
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
        sensors = _S_GYRO | _S_ACC | _S_MAG | _S_BARO | _S_GPS | _S_AHRS | _S_BATT
        ctrl = _S_RATE | _S_ATT | _S_YAW | _S_ALT | _S_XY
        present = sensors | ctrl | _S_MOT | _S_PREARM | _S_GEOFENCE
        fence_on = self.fence_limits()[0]
        enabled = sensors | ctrl | _S_PREARM | (_S_MOT if self.armed else 0) | \
            (_S_GEOFENCE if fence_on else 0)
        health = _S_GYRO | _S_ACC | _S_MAG | _S_BARO | _S_RATE | _S_ATT | _S_YAW \
            | _S_ALT | _S_MOT
        if not self.estimate_bad:
            health |= _S_AHRS
        if self.ready and not self.estimate_bad:
            health |= _S_GPS | _S_XY
        if not self.fence_breaches:
            health |= _S_GEOFENCE
        low, _ = self.battery_thresholds()
        if self.battery > low:
            health |= _S_BATT
        if self.ready and (self.armed or self.landed) and self.battery > low \
                and self.arm_refusal() is None:
            health |= _S_PREARM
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

    # ================================================================== introspection
    def position_ned(self) -> tuple[float, float, float]:
        """True position (the airframe)."""
        s = self.quad.state
        return s.x, s.y, s.z

    def estimated_position_ned(self) -> tuple[float, float, float]:
        e = self.est
        return e.x, e.y, e.z


Autopilot._HANDLERS = {
    "HEARTBEAT": Autopilot._on_heartbeat,
    "COMMAND_LONG": Autopilot._on_command_long,
    "COMMAND_INT": Autopilot._on_command_int,
    "SET_MODE": Autopilot._on_set_mode,
    "TIMESYNC": Autopilot._on_timesync,
    "SETUP_SIGNING": Autopilot._on_setup_signing,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": Autopilot._on_set_position_target_global_int,
    "PARAM_REQUEST_READ": Autopilot._on_param_request_read,
    "PARAM_REQUEST_LIST": Autopilot._on_param_request_list,
    "PARAM_SET": Autopilot._on_param_set,
    "MISSION_COUNT": Autopilot._on_mission_count,
    "MISSION_ITEM_INT": Autopilot._on_mission_item_int,
    "MISSION_ITEM": Autopilot._on_mission_item,
    "MISSION_REQUEST_LIST": Autopilot._on_mission_request_list,
    "MISSION_REQUEST_INT": Autopilot._on_mission_request_int,
    "MISSION_REQUEST": Autopilot._on_mission_request,
    "MISSION_CLEAR_ALL": Autopilot._on_mission_clear_all,
    "MISSION_ACK": Autopilot._on_mission_ack,
}
