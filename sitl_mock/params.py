"""Parameters of each flavour: names, types, real defaults, units, and their wire encoding.

The parameter protocol (PARAM_REQUEST_READ by name or index, PARAM_REQUEST_LIST, PARAM_SET,
each answered with PARAM_VALUE) carries every value in a float field:

* PX4 sends INT32 parameters *byte-wise*: the four bytes of the int32 are reinterpreted as a
  float (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`` in AUTOPILOT_VERSION;
  PX4 ``mavlink_parameters.cpp``), REAL32 as floats.
* ArduPilot *C-casts*: ``param_value = (float)value`` for its AP_Int8/16/32 parameters, with
  the type MAV_PARAM_TYPE_INT8/INT16/INT32 (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``;
  ArduPilot ``AP_Param``/``GCS_Param.cpp``).

Defaults are the autopilots' own (PX4 main: ``mc_pos_control`` *_params.yaml,
``navigator/geofence_params.yaml``, ``commander`` params; ArduCopter 4.5: ``AC_WPNav.cpp``,
``AC_PosControl.cpp``, ``AC_Fence.cpp``, ``Parameters.cpp``). ArduPilot's speeds are in cm/s
and accelerations in cm/s² (``WPNAV_SPEED`` 1000 cm/s = 10 m/s, ``WPNAV_ACCEL`` 250 cm/s²).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

# MAV_PARAM_TYPE
UINT8, INT8, UINT16, INT16, UINT32, INT32, REAL32 = 1, 2, 3, 4, 5, 6, 9
_INT_RANGE = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-2**31, 2**31 - 1),
              UINT8: (0, 255), UINT16: (0, 65535), UINT32: (0, 2**32 - 1)}


class ParamError(ValueError):
    """An unknown parameter or a value it cannot take (one line)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: MAV_PARAM_TYPE, default, unit and an optional valid range."""

    name: str
    ptype: int
    default: float
    unit: str = ""
    lo: float | None = None
    hi: float | None = None

    @property
    def is_int(self) -> bool:
        return self.ptype != REAL32

    def check(self, value: float) -> float:
        """The value as stored. Like the autopilots, only the type is enforced (finite, an
        integer of the type's range); ``lo``/``hi`` are the documented range, advisory as
        ArduPilot's @Range and PX4's min/max (neither refuses a PARAM_SET outside them)."""
        if not math.isfinite(value):
            raise ParamError(f"{self.name}: {value!r} is not a finite number")
        if self.is_int:
            if value != int(value):
                raise ParamError(f"{self.name}: must be an integer, not {value:g}")
            lo, hi = _INT_RANGE[self.ptype]
            if not lo <= value <= hi:
                raise ParamError(f"{self.name}: {value:g} out of the type's range {lo}..{hi}")
            value = int(value)
        return value


def _f(name: str, default: float, unit: str = "", lo: float | None = None,
       hi: float | None = None) -> ParamSpec:
    return ParamSpec(name, REAL32, default, unit, lo, hi)


def _i(name: str, default: int, ptype: int = INT32, unit: str = "", lo: float | None = None,
       hi: float | None = None) -> ParamSpec:
    return ParamSpec(name, ptype, default, unit, lo, hi)


def px4_specs(sysid: int) -> list[ParamSpec]:
    """PX4 (main / v1.14+) parameters the mock honours, with PX4's defaults."""
    return [
        _i("MAV_SYS_ID", sysid, lo=1, hi=255),
        _i("SYS_HITL", 0),
        _f("MIS_TAKEOFF_ALT", 2.5, "m", 0.0),
        _f("MPC_TKO_SPEED", 1.5, "m/s", 0.0),
        _f("MPC_TKO_RAMP_T", 3.0, "s", 0.1, 10.0),  # smooth takeoff ramp (Takeoff.cpp)
        _f("COM_SPOOLUP_TIME", 1.0, "s", 0.0, 30.0),  # motors spool up before any thrust
        _f("MPC_LAND_SPEED", 0.7, "m/s", 0.0),
        _f("MPC_LAND_ALT1", 10.0, "m", 0.0),  # above: land at MPC_Z_V_AUTO_DN
        _f("MPC_LAND_ALT2", 5.0, "m", 0.0),  # below: land at MPC_LAND_SPEED
        _f("MPC_Z_V_AUTO_DN", 1.5, "m/s", 0.0),
        _f("MPC_Z_V_AUTO_UP", 3.0, "m/s", 0.0),
        _f("MPC_XY_CRUISE", 5.0, "m/s", 0.0),
        # limits that bound flight (mc_pos_control limits); offboard clips velocity to them
        _f("MPC_XY_VEL_MAX", 12.0, "m/s", 0.0),
        _f("MPC_Z_VEL_MAX_UP", 3.0, "m/s", 0.0),
        _f("MPC_Z_VEL_MAX_DN", 1.5, "m/s", 0.0),
        _f("MPC_ACC_HOR_MAX", 5.0, "m/s^2", 0.0),
        _f("MPC_ACC_HOR", 3.0, "m/s^2", 0.0),
        _f("MPC_ACC_UP_MAX", 4.0, "m/s^2", 0.0),
        _f("MPC_ACC_DOWN_MAX", 3.0, "m/s^2", 0.0),
        _f("MPC_JERK_AUTO", 4.0, "m/s^3", 0.0),
        _f("MPC_JERK_MAX", 8.0, "m/s^3", 0.0),
        _f("MPC_TILTMAX_AIR", 45.0, "deg", 0.0, 89.0),
        # heading in the automatic modes (FlightTaskAuto heading smoothing, GotoControl); not
        # applied to offboard setpoints (those reach the position controller unshaped)
        _f("MPC_YAWRAUTO_MAX", 60.0, "deg/s", 5.0, 360.0),
        _f("MPC_YAWRAUTO_ACC", 20.0, "deg/s^2", 5.0, 360.0),
        # gains (multicopter_position_control_gain_params.yaml)
        _f("MPC_XY_P", 0.95, "1/s", 0.0),
        _f("MPC_XY_VEL_P_ACC", 1.8, "1/s", 0.0),
        _f("MPC_XY_VEL_I_ACC", 0.4, "1/s^2", 0.0),
        _f("MPC_XY_VEL_D_ACC", 0.2, "", 0.0),
        _f("MPC_Z_P", 1.0, "1/s", 0.0),
        _f("MPC_Z_VEL_P_ACC", 4.0, "1/s", 0.0),
        _f("MPC_Z_VEL_I_ACC", 2.0, "1/s^2", 0.0),
        _f("MPC_Z_VEL_D_ACC", 0.0, "", 0.0),
        _f("MPC_THR_HOVER", 0.5, "", 0.1, 0.8),
        _f("MPC_THR_MIN", 0.12, "", 0.0, 1.0),
        _f("MPC_THR_MAX", 1.0, "", 0.0, 1.0),
        _f("MPC_THR_XY_MARG", 0.3, "", 0.0, 0.5),
        # attitude: yaw (mc_att_control): rate setpoint = P * yaw weight * error + feed-forward
        _f("MC_YAW_P", 2.8, "1/s", 0.0),
        _f("MC_YAW_WEIGHT", 0.4, "", 0.0, 1.0),
        _f("MC_YAWRATE_MAX", 200.0, "deg/s", 0.0),
        # yaw-rate loop (mc_rate_control) and SIH's yaw moment and inertia (simulator_sih):
        # they bound how fast the heading can follow (sitl_mock.physics)
        _f("MC_YAWRATE_P", 0.2, "", 0.0, 0.6),
        _f("MC_YAWRATE_K", 1.0, "", 0.0, 5.0),
        _f("SIH_Q_MAX", 0.1, "Nm", 0.0),
        _f("SIH_IZZ", 0.03, "kgm^2", 0.0),
        # commander: offboard loss, failsafes, disarm
        _f("COM_OF_LOSS_T", 1.0, "s", 0.0, 60.0),
        # 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm
        _i("COM_OBL_RC_ACT", 0, lo=0, hi=7),
        _f("COM_FAIL_ACT_T", 5.0, "s", 0.0, 25.0),
        _i("COM_DL_LOSS_T", 10, unit="s", lo=5, hi=300),
        # 0 Disabled (PX4's default), 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm
        _i("NAV_DLL_ACT", 0, lo=0, hi=6),
        _f("COM_DISARM_LAND", 2.0, "s"),
        _f("COM_DISARM_PRFLT", 10.0, "s"),
        _f("RTL_RETURN_ALT", 60.0, "m", 0.0),
        _f("BAT_LOW_THR", 0.15, "", 0.0, 1.0),
        _f("BAT_CRIT_THR", 0.07, "", 0.0, 1.0),
        _f("BAT_EMERGEN_THR", 0.05, "", 0.0, 1.0),
        # 0 Warning, 2 Land, 3 Return at critical / Land at emergency
        _i("COM_LOW_BAT_ACT", 0, lo=0, hi=3),
        # geofence (navigator/geofence_params.yaml)
        _i("GF_ACTION", 2, lo=0, hi=5),  # 0 None 1 Warning 2 Hold 3 Return 4 Terminate 5 Land
        _i("GF_SOURCE", 0, lo=0, hi=1),
        _f("GF_MAX_HOR_DIST", 0.0, "m", 0.0, 10000.0),  # 0: disabled
        _f("GF_MAX_VER_DIST", 0.0, "m", 0.0, 10000.0),  # 0: disabled
        _i("GF_PREDICT", 0, lo=0, hi=1),
    ]


def ardupilot_specs(sysid: int) -> list[ParamSpec]:
    """ArduCopter (4.5) parameters the mock honours, with ArduCopter's defaults and units."""
    return [
        # ArduPilot master: MAV_SYSID and MAV_GCS_SYSID (GCS.cpp) replace SYSID_THISMAV and
        # SYSID_MYGCS (ArduCopter Parameters.cpp converts the old values once)
        _i("MAV_SYSID", sysid, INT16, lo=1, hi=255),
        # GUIDED and auto navigation limits (AC_WPNav): cm/s and cm/s^2
        _f("WPNAV_SPEED", 1000.0, "cm/s", 20.0, 2000.0),
        _f("WPNAV_SPEED_UP", 250.0, "cm/s", 10.0, 1000.0),
        _f("WPNAV_SPEED_DN", 150.0, "cm/s", 10.0, 500.0),
        _f("WPNAV_ACCEL", 250.0, "cm/s^2", 50.0, 500.0),
        _f("WPNAV_ACCEL_Z", 100.0, "cm/s^2", 50.0, 500.0),
        _f("WPNAV_JERK", 1.0, "m/s^3", 1.0, 20.0),
        _f("WPNAV_RADIUS", 200.0, "cm", 5.0, 1000.0),
        # position controller (AC_PosControl): shaping jerk and the P / PID gains
        _f("PSC_JERK_XY", 5.0, "m/s^3", 1.0, 20.0),
        _f("PSC_JERK_Z", 5.0, "m/s^3", 5.0, 50.0),
        _f("PSC_POSXY_P", 1.0, "1/s", 0.5, 2.0),
        _f("PSC_VELXY_P", 2.0, "1/s", 0.1, 6.0),
        _f("PSC_VELXY_I", 1.0, "1/s^2", 0.02, 1.0),
        _f("PSC_VELXY_D", 0.5, "", 0.0, 1.0),
        _f("PSC_POSZ_P", 1.0, "1/s", 1.0, 3.0),
        _f("PSC_VELZ_P", 5.0, "1/s", 1.0, 8.0),
        _f("PSC_VELZ_I", 0.0, "1/s^2", 0.0, 10.0),
        _i("ANGLE_MAX", 3000, INT16, "cdeg", 1000, 8000),
        _f("ATC_ANG_YAW_P", 4.5, "1/s", 0.0, 10.0),
        # yaw (AC_AttitudeControl): the heading target's rate is limited to ATC_SLEW_YAW (and
        # ATC_RATE_Y_MAX if set), its acceleration to ATC_ACCEL_Y_MAX, shaped with ATC_INPUT_TC
        _f("ATC_SLEW_YAW", 6000.0, "cdeg/s", 500.0, 18000.0),
        _f("ATC_RATE_Y_MAX", 0.0, "deg/s", 0.0, 1080.0),  # 0: no limit
        _f("ATC_ACCEL_Y_MAX", 27000.0, "cdeg/s^2", 0.0, 72000.0),  # 0: no limit
        _f("ATC_INPUT_TC", 0.15, "s", 0.0, 1.0),
        _f("GUID_TIMEOUT", 3.0, "s", 0.1, 5.0),
        # RTL, landing, takeoff
        _i("RTL_ALT", 1500, INT32, "cm", 200, 300000),
        _i("RTL_SPEED", 0, INT16, "cm/s", 0, 2000),  # 0: WPNAV_SPEED
        _i("LAND_SPEED", 50, INT16, "cm/s", 30, 200),
        _i("LAND_SPEED_HIGH", 0, INT16, "cm/s", 0, 500),  # 0: WPNAV_SPEED_DN
        _i("LAND_ALT_LOW", 1000, INT16, "cm", 100, 10000),
        _i("PILOT_SPEED_UP", 250, INT16, "cm/s", 50, 500),
        _f("PILOT_TKOFF_ALT", 0.0, "cm"),
        # failsafes
        # GCS failsafe (Parameters.cpp): 0 disabled (ArduCopter's default), 1 RTL, 2 RTL,
        # 3 SmartRTL or RTL, 4 SmartRTL or Land, 5 Land, 6 DO_LAND_START or RTL, 7 Brake or Land
        _i("FS_GCS_ENABLE", 0, INT8, lo=0, hi=7),
        _f("FS_GCS_TIMEOUT", 5.0, "s", 2.0, 120.0),
        # bits: 0 continue in Auto on RC failsafe, 1 Auto on GCS failsafe, 2 Guided on RC
        # failsafe, 3 landing on any failsafe, 4 pilot controlled modes on GCS failsafe (the
        # default since 4.1: GCS_CONTINUE_IF_PILOT_CONTROL), 5 release gripper
        _i("FS_OPTIONS", 16, INT32, lo=0, hi=63),
        _i("MAV_GCS_SYSID", 255, INT16, lo=1, hi=255),  # the GCS whose heartbeat counts
        _i("FS_EKF_ACTION", 1, INT8, lo=0, hi=3),  # 1 Land
        _f("FS_EKF_THRESH", 0.8, "", 0.0, 1.0),
        _i("DISARM_DELAY", 10, INT8, "s", 0, 127),
        _f("BATT_CAPACITY", 5000.0, "mAh", 0.0),
        _f("BATT_LOW_MAH", 0.0, "mAh", 0.0),  # 0: disabled
        _f("BATT_CRT_MAH", 0.0, "mAh", 0.0),
        _i("BATT_FS_LOW_ACT", 0, INT8, lo=0, hi=5),  # 0 none, 1 Land, 2 RTL
        _i("BATT_FS_CRT_ACT", 0, INT8, lo=0, hi=5),
        # geofence (AC_Fence)
        _i("FENCE_ENABLE", 0, INT8, lo=0, hi=1),
        _i("FENCE_TYPE", 7, INT8, lo=0, hi=15),  # bits: 0 max alt, 1 circle, 2 polygon, 3 min alt
        # 0 Report only, 1 RTL or Land, 2 Always Land, 3 SmartRTL or RTL or Land,
        # 4 Brake or Land, 5 SmartRTL or Land
        _i("FENCE_ACTION", 1, INT8, lo=0, hi=5),
        _f("FENCE_ALT_MAX", 100.0, "m", 10.0, 1000.0),
        _f("FENCE_ALT_MIN", -10.0, "m", -100.0, 100.0),
        _f("FENCE_RADIUS", 300.0, "m", 30.0, 10000.0),
        _f("FENCE_MARGIN", 2.0, "m", 1.0, 10.0),
        _i("FENCE_TOTAL", 0, INT16, lo=0),
        _i("FENCE_AUTOENABLE", 0, INT8, lo=0, hi=3),
        _i("FENCE_OPTIONS", 0, INT16, lo=0),
        _i("AVOID_ENABLE", 3, INT8, lo=0, hi=7),  # bits: 0 fence, 1 proximity, 2 beacon fence
        # SITL (SIM_Aircraft add_shove_forces): a body-frame acceleration for SIM_SHOVE_TIME ms,
        # started by setting SIM_SHOVE_TIME, which returns to 0 when the shove is over
        _f("SIM_SHOVE_X", 0.0, "m/s^2"),
        _f("SIM_SHOVE_Y", 0.0, "m/s^2"),
        _f("SIM_SHOVE_Z", 0.0, "m/s^2"),
        _i("SIM_SHOVE_TIME", 0, INT32, "ms", 0, 60000),
    ]


class ParamTable:
    """Values by name in a fixed order (the PARAM_VALUE index), with the flavour's encoding."""

    def __init__(self, specs: Iterable[ParamSpec], bytewise: bool,
                 overrides: Mapping[str, float] | None = None) -> None:
        self.specs: dict[str, ParamSpec] = {s.name: s for s in specs}
        self.names: list[str] = list(self.specs)
        self._index = {n: i for i, n in enumerate(self.names)}
        self.bytewise = bytewise
        self.values: dict[str, float] = {n: s.default for n, s in self.specs.items()}
        self._listeners: list[Callable[[str, float], None]] = []
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __contains__(self, name: str) -> bool:
        return name in self.specs

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def index(self, name: str) -> int:
        return self._index[name]

    def on_change(self, listener: Callable[[str, float], None]) -> None:
        self._listeners.append(listener)

    def set(self, name: str, value: float) -> float:
        """Set a value (checked against type and range); raises :class:`ParamError`."""
        spec = self.specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        value = spec.check(float(value))
        self.values[name] = value
        for listener in self._listeners:
            listener(name, value)
        return value

    # ------------------------------------------------------------------ wire encoding
    def encode(self, name: str) -> tuple[float, int]:
        """(param_value float for the wire, MAV_PARAM_TYPE)."""
        spec = self.specs[name]
        value = self.values[name]
        if not spec.is_int:
            return float(value), REAL32
        if self.bytewise:
            fmt = {INT8: "<b3x", UINT8: "<B3x", INT16: "<h2x", UINT16: "<H2x", INT32: "<i",
                   UINT32: "<I"}[spec.ptype]
            return struct.unpack("<f", struct.pack(fmt, int(value)))[0], spec.ptype
        return float(value), spec.ptype

    def decode(self, name: str, wire: float) -> float:
        """The value a PARAM_SET carries for ``name`` (the inverse of :meth:`encode`)."""
        spec = self.specs[name]
        if not spec.is_int:
            return float(wire)
        if self.bytewise:
            raw = struct.pack("<f", wire)
            fmt = {INT8: "<b3x", UINT8: "<B3x", INT16: "<h2x", UINT16: "<H2x", INT32: "<i",
                   UINT32: "<I"}[spec.ptype]
            return float(struct.unpack(fmt, raw)[0])
        if not math.isfinite(wire):
            return wire
        return float(round(wire))


def parse_assignments(items: Iterable[str], flag: str = "--param") -> dict[str, float]:
    """``NAME=VALUE`` strings to a dict; raises :class:`ParamError` naming the item."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        try:
            if not sep or not name:
                raise ValueError
            value = float(text)
        except ValueError:
            raise ParamError(f"{flag}: expected NAME=NUMBER, not {item!r}") from None
        if not math.isfinite(value):
            raise ParamError(f"{flag}: {name}: {text!r} is not a finite number")
        out[name] = value
    return out


def check_assignments(autopilot: str, values: Mapping[str, float]) -> None:
    """Raise :class:`ParamError` if a name is unknown to ``autopilot`` or a value invalid."""
    specs = {s.name: s for s in (px4_specs(1) if autopilot == "px4" else ardupilot_specs(1))}
    for name, value in values.items():
        spec = specs.get(name)
        if spec is None:
            raise ParamError(f"--param: unknown {autopilot} parameter {name!r}")
        try:
            spec.check(value)
        except ParamError as exc:
            raise ParamError(f"--param: {exc}") from None
