"""Typed vehicle state in the mission ENU frame, updated from telemetry.

:class:`StateTracker` is a MAVLink listener (it runs in the link's receiver thread) that keeps a
:class:`VehicleState`; :meth:`StateTracker.snapshot` returns an immutable copy for other threads.
Positions and velocities are converted to the mission ENU frame by the vehicle's
:class:`~vehicles.frames.LocalFrame` (known once its ``GPS_GLOBAL_ORIGIN`` or ``HOME_POSITION``
arrived); until then only the raw local values are kept.

Position estimate valid ⇔ the origin is known, ``LOCAL_POSITION_NED`` arrived within
``stale_after`` s, and — where the autopilot reports its estimator (PX4 ``ESTIMATOR_STATUS``,
ArduPilot ``EKF_STATUS_REPORT``) — the estimate is good (:class:`EstimatorStatus`).

The two reports share the low flag bits (attitude 1, horizontal velocity 2, vertical velocity 4,
relative horizontal position 8, absolute horizontal position 16, absolute vertical position 32,
…, constant-position mode 128) but not the high ones: bit 1024 is PX4's ``ESTIMATOR_GPS_GLITCH``
and ArduPilot's ``EKF_UNINITIALIZED``; ArduPilot's GPS glitch is 32768, PX4's accelerometer
error 2048. Good ⇔ the six "needed" bits are set and no "bad" bit is — except PX4's
constant-position mode while the vehicle is on the ground: PX4's EKF sets it whenever the
vehicle is at rest (ekf_helper.cpp ``get_ekf_soln_status``: const_pos_mode = fake_pos ||
valid_fake_pos || vehicle_at_rest, with GNSS in use), so at rest it is not a fault (in the air it
is). ArduPilot's EKF3 sets it only without any position aiding (AP_NavEKF3_Control.cpp:
PV_AidingMode == AID_NONE), a fault on the ground too.

Arming readiness as the autopilot itself says it: ``SYS_STATUS`` bit
``MAV_SYS_STATUS_PREARM_CHECK`` (:data:`PREARM_CHECK`) in ``onboard_control_sensors_health`` —
PX4 (mavlink streams/SYS_STATUS.hpp) sets it when its health and arming checks allow arming in
the current mode (``can_arm_mode_flags``), and never marks it present or enabled; ArduPilot
(GCS.cpp) marks it present, enabled when any ARMING_CHECK is on, healthy when armed or its
pre-arm checks pass. :attr:`VehicleState.sensors_present` / ``sensors_enabled`` /
``sensors_health`` keep the three masks; the flavours read them
(:meth:`vehicles.autopilots.base.Autopilot.preflight_problems`) — only a report received
:data:`PREARM_SETTLE` s after the estimator turned good (:attr:`VehicleState.estimator_ok_since`):
the autopilot's arming checks follow its estimate at their own rate, and a SYS_STATUS sent just
before the position became valid still says "cannot arm".
"""

from __future__ import annotations

import enum
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vehicles.frames import Geodetic, LocalFrame, origin_from_home
from vehicles.link import LinkHealth

# estimator flag bits shared by ESTIMATOR_STATUS (PX4) and EKF_STATUS_REPORT (ArduPilot)
POS_HORIZ_ABS = 16
POS_VERT_ABS = 32
CONST_POS_MODE = 128
MAV_MODE_FLAG_SAFETY_ARMED = 128
PREARM_CHECK = 1 << 28  # MAV_SYS_STATUS_PREARM_CHECK
PREARM_SETTLE = 2.0  # s after the estimator turned good before a pre-arm verdict counts


def prearm_verdict_due(state: Any) -> bool:
    """The last SYS_STATUS came :data:`PREARM_SETTLE` s or more after the estimator turned
    good (a verdict the autopilot reached with its estimate good)."""
    since = state.estimator_ok_since
    return math.isfinite(since) and state.sys_status_time - since >= PREARM_SETTLE


def prearm_verdict_pending(state: Any) -> bool:
    """The estimator is good but no SYS_STATUS since counts yet (:func:`prearm_verdict_due`):
    one that does comes within :data:`PREARM_SETTLE` s plus a report period."""
    return math.isfinite(state.estimator_ok_since) and not prearm_verdict_due(state)

_NEEDED = ((1, "ATTITUDE"), (2, "VELOCITY_HORIZ"), (4, "VELOCITY_VERT"), (8, "POS_HORIZ_REL"),
           (16, "POS_HORIZ_ABS"), (32, "POS_VERT_ABS"))
#: message -> (flag name prefix, bad bits)
_ESTIMATOR_REPORTS = {
    "ESTIMATOR_STATUS": ("ESTIMATOR_", ((128, "CONST_POS_MODE"), (1024, "GPS_GLITCH"),
                                        (2048, "ACCEL_ERROR"))),
    "EKF_STATUS_REPORT": ("EKF_", ((128, "CONST_POS_MODE"), (1024, "UNINITIALIZED"),
                                   (32768, "GPS_GLITCHING"))),
}


@dataclass(frozen=True)
class EstimatorStatus:
    """A decoded estimator report: ``missing`` needed flags, ``bad`` flags set (full names,
    e.g. ``EKF_POS_HORIZ_ABS``, ``EKF_GPS_GLITCHING``)."""

    source: str  # ESTIMATOR_STATUS | EKF_STATUS_REPORT
    flags: int
    missing: tuple[str, ...]
    bad: tuple[str, ...]
    #: PX4's constant-position mode reported while on the ground (at rest: not a fault)
    held_at_rest: bool = False

    @property
    def ok(self) -> bool:
        """Fit to fly on: every needed flag set, no bad flag (the preflight check)."""
        return not self.missing and not self.bad

    @property
    def position_ok(self) -> bool:
        """The absolute position is usable (horizontal and vertical absolute flags set)."""
        return bool(self.flags & POS_HORIZ_ABS) and bool(self.flags & POS_VERT_ABS)

    @classmethod
    def decode(cls, source: str, flags: int, on_ground: bool = False) -> EstimatorStatus:
        """The report's flags; ``on_ground``: the vehicle is on the ground, where PX4's
        ``ESTIMATOR_STATUS`` constant-position mode means "at rest", not a fault."""
        prefix, bad_bits = _ESTIMATOR_REPORTS[source]
        missing = tuple(prefix + n for bit, n in _NEEDED if not flags & bit)
        held = source == "ESTIMATOR_STATUS" and on_ground and bool(flags & CONST_POS_MODE)
        bad = tuple(prefix + n for bit, n in bad_bits if flags & bit
                    and not (held and bit == CONST_POS_MODE))
        return cls(source, int(flags), missing, bad, held)

    def describe(self) -> str:
        """``"EKF_STATUS_REPORT: EKF_POS_HORIZ_ABS not set; EKF_GPS_GLITCHING set"``."""
        if self.ok:
            rest = ", constant-position mode at rest" if self.held_at_rest else ""
            return f"{self.source}: ok (flags {self.flags:#x}{rest})"
        parts = []
        if self.missing:
            parts.append(", ".join(self.missing) + " not set")
        if self.bad:
            parts.append(", ".join(self.bad) + " set")
        return f"{self.source}: " + "; ".join(parts)


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Attitude:
    """Roll, pitch (rad) and yaw in ENU (0 = east, CCW)."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


@dataclass(frozen=True)
class VehicleState:
    """What is known about a vehicle; times are the link clock's seconds (nan: never)."""

    vehicle_id: str
    position: np.ndarray | None = None  # mission ENU, m
    velocity: np.ndarray | None = None  # mission ENU, m/s
    position_ned: np.ndarray | None = None  # vehicle local NED, m
    velocity_ned: np.ndarray | None = None
    position_time: float = math.nan
    attitude: Attitude = field(default_factory=Attitude)
    attitude_time: float = math.nan
    mode: str = "UNKNOWN"
    base_mode: int = 0
    custom_mode: int = 0
    armed: bool = False
    offboard: bool = False
    system_status: int = 0
    heartbeat_time: float = math.nan
    landed: LandedState = LandedState.UNDEFINED
    landed_time: float = math.nan  # when EXTENDED_SYS_STATE last came
    battery_voltage: float | None = None  # V
    battery_remaining: float | None = None  # 0..1
    global_position: Geodetic | None = None
    origin: Geodetic | None = None
    home: Geodetic | None = None
    home_ned: np.ndarray | None = None
    estimator_ok: bool | None = None  # None: the autopilot does not report it
    estimator: EstimatorStatus | None = None  # the last report, decoded
    estimator_time: float = math.nan
    #: since when the estimator report has been good (nan: it is not, or never came)
    estimator_ok_since: float = math.nan
    capabilities: int | None = None  # AUTOPILOT_VERSION.capabilities
    #: SYS_STATUS onboard_control_sensors_present / _enabled / _health (None: not received)
    sensors_present: int | None = None
    sensors_enabled: int | None = None
    sensors_health: int | None = None
    sys_status_time: float = math.nan
    statustext: str = ""
    statustext_time: float = math.nan
    link: LinkHealth | None = None

    def position_valid(self, now: float, stale_after: float = 1.0) -> bool:
        """A recent position in the mission frame that the estimator calls absolute."""
        return (self.position is not None and now - self.position_time <= stale_after
                and (self.estimator is None or self.estimator.position_ok))

    @property
    def on_ground(self) -> bool:
        return self.landed == LandedState.ON_GROUND or (
            self.landed == LandedState.UNDEFINED and not self.armed)

    def as_dict(self) -> dict[str, Any]:
        def vec(v: np.ndarray | None) -> list[float] | None:
            return None if v is None else [float(c) for c in v]

        return {
            "vehicle_id": self.vehicle_id, "position": vec(self.position),
            "velocity": vec(self.velocity), "position_ned": vec(self.position_ned),
            "velocity_ned": vec(self.velocity_ned),
            "roll": self.attitude.roll, "pitch": self.attitude.pitch, "yaw": self.attitude.yaw,
            "mode": self.mode, "armed": self.armed, "offboard": self.offboard,
            "landed": self.landed.name, "battery_voltage": self.battery_voltage,
            "battery_remaining": self.battery_remaining, "estimator_ok": self.estimator_ok,
            "estimator": None if self.estimator is None else self.estimator.describe(),
            "link": None if self.link is None else self.link.as_dict(),
        }


def _updated(state: VehicleState, changes: dict[str, Any]) -> VehicleState:
    """``dataclasses.replace`` without re-running ``__init__`` (the receiver does this ~60
    times a second per vehicle; the fields are validated by the handlers)."""
    new = object.__new__(VehicleState)
    new.__dict__.update(state.__dict__)
    new.__dict__.update(changes)
    return new


class StateTracker:
    """Builds a :class:`VehicleState` from MAVLink messages (a link listener).

    ``decode_mode(base_mode, custom_mode) -> (name, offboard)`` comes from the autopilot
    flavour; ``mission_origin`` is the mission's geodetic origin (the frame of ``position``).
    ``on_mode_change(old, new)`` is called (in the receiver thread) when mode or arming changes.
    """

    def __init__(self, vehicle_id: str, mission_origin: Any,
                 decode_mode: Callable[[int, int], tuple[str, bool]],
                 on_change: Callable[[VehicleState, VehicleState], None] | None = None) -> None:
        self.vehicle_id = vehicle_id
        self.mission_origin = Geodetic.of(mission_origin)
        self._decode_mode = decode_mode
        self._on_change = on_change
        self._lock = threading.Lock()
        self._state = VehicleState(vehicle_id)
        self.frame: LocalFrame | None = None
        self._origin_from_home = False
        self._handlers: dict[str, Callable[[Any, float], dict[str, Any]]] = {
            "HEARTBEAT": self._heartbeat,
            "LOCAL_POSITION_NED": self._local_position,
            "ATTITUDE": self._attitude,
            "GPS_GLOBAL_ORIGIN": self._gps_origin,
            "HOME_POSITION": self._home,
            "GLOBAL_POSITION_INT": self._global_position,
            "EXTENDED_SYS_STATE": self._extended,
            "SYS_STATUS": self._sys_status,
            "BATTERY_STATUS": self._battery,
            "ESTIMATOR_STATUS": self._estimator,
            "EKF_STATUS_REPORT": self._estimator,
            "STATUSTEXT": self._statustext,
            "AUTOPILOT_VERSION": self._autopilot_version,
        }

    def snapshot(self) -> VehicleState:
        with self._lock:
            return self._state

    def __call__(self, msg: Any, now: float) -> None:
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            return
        with self._lock:
            old = self._state
            changes = handler(msg, now)
            if not changes:
                return
            self._state = new = _updated(old, changes)
        if self._on_change is not None and (old.mode != new.mode or old.armed != new.armed
                                            or old.offboard != new.offboard
                                            or old.landed != new.landed):
            self._on_change(old, new)

    # ---- handlers (called with the lock held) --------------------------------------------
    def _heartbeat(self, msg: Any, now: float) -> dict[str, Any]:
        if msg.get_srcComponent() != 1:
            return {}
        name, offboard = self._decode_mode(msg.base_mode, msg.custom_mode)
        return {"mode": name, "offboard": offboard, "base_mode": msg.base_mode,
                "custom_mode": msg.custom_mode, "system_status": msg.system_status,
                "armed": bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
                "heartbeat_time": now}

    def _local_position(self, msg: Any, now: float) -> dict[str, Any]:
        p_ned = np.array([msg.x, msg.y, msg.z])
        v_ned = np.array([msg.vx, msg.vy, msg.vz])
        out: dict[str, Any] = {"position_ned": p_ned, "velocity_ned": v_ned,
                               "position_time": now}
        if self.frame is not None:
            out["position"] = self.frame.position_to_mission(p_ned)
            out["velocity"] = self.frame.vector_to_mission(v_ned)
        return out

    def _attitude(self, msg: Any, now: float) -> dict[str, Any]:
        yaw = self.frame.yaw_to_mission(msg.yaw) if self.frame is not None else (
            math.pi / 2 - msg.yaw)
        return {"attitude": Attitude(msg.roll, msg.pitch, float(yaw)), "attitude_time": now}

    def _set_origin(self, origin: Geodetic) -> dict[str, Any]:
        self.frame = LocalFrame.between(self.mission_origin, origin)
        out: dict[str, Any] = {"origin": origin}
        s = self._state
        if s.position_ned is not None:
            out["position"] = self.frame.position_to_mission(s.position_ned)
            out["velocity"] = self.frame.vector_to_mission(s.velocity_ned)
        return out

    def _gps_origin(self, msg: Any, now: float) -> dict[str, Any]:
        origin = Geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        if self._state.origin == origin and not self._origin_from_home:
            return {}
        self._origin_from_home = False
        return self._set_origin(origin)

    def _home(self, msg: Any, now: float) -> dict[str, Any]:
        home = Geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        home_ned = np.array([msg.x, msg.y, msg.z])
        out: dict[str, Any] = {"home": home, "home_ned": home_ned}
        if self._state.origin is None:
            self._origin_from_home = True
            out.update(self._set_origin(origin_from_home(home, home_ned)))
        return out

    def _global_position(self, msg: Any, now: float) -> dict[str, Any]:
        return {"global_position": Geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)}

    def _extended(self, msg: Any, now: float) -> dict[str, Any]:
        try:
            return {"landed": LandedState(msg.landed_state), "landed_time": now}
        except ValueError:
            return {}

    def _sys_status(self, msg: Any, now: float) -> dict[str, Any]:
        out: dict[str, Any] = {"sensors_present": int(msg.onboard_control_sensors_present),
                               "sensors_enabled": int(msg.onboard_control_sensors_enabled),
                               "sensors_health": int(msg.onboard_control_sensors_health),
                               "sys_status_time": now}
        if msg.voltage_battery not in (0, 0xFFFF):
            out["battery_voltage"] = msg.voltage_battery / 1000.0
        if msg.battery_remaining >= 0:
            out["battery_remaining"] = msg.battery_remaining / 100.0
        return out

    def _battery(self, msg: Any, now: float) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if msg.battery_remaining >= 0:
            out["battery_remaining"] = msg.battery_remaining / 100.0
        cells = [v for v in msg.voltages if v not in (0xFFFF, 0)]
        if cells:
            out["battery_voltage"] = sum(cells) / 1000.0
        return out

    def _estimator(self, msg: Any, now: float) -> dict[str, Any]:
        status = EstimatorStatus.decode(msg.get_type(), int(msg.flags),
                                        on_ground=self._state.on_ground)
        out: dict[str, Any] = {"estimator_ok": status.ok, "estimator": status,
                               "estimator_time": now}
        if not status.ok:
            out["estimator_ok_since"] = math.nan
        elif self._state.estimator_ok is not True:
            out["estimator_ok_since"] = now
        return out

    def _autopilot_version(self, msg: Any, now: float) -> dict[str, Any]:
        return {"capabilities": int(msg.capabilities)}

    def _statustext(self, msg: Any, now: float) -> dict[str, Any]:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        return {"statustext": text.rstrip("\x00"), "statustext_time": now}

    def set_link(self, health: LinkHealth) -> None:
        with self._lock:
            self._state = _updated(self._state, {"link": health})
