"""ArduPilot (Copter) quirks: mode numbers, GUIDED entry, takeoff.

ArduCopter's ``custom_mode`` is its flight-mode number (GUIDED = 4, LOITER = 5, RTL = 6,
LAND = 9, BRAKE = 17, ...), set with ``MAV_CMD_DO_SET_MODE`` (CUSTOM_MODE_ENABLED, number).
Offboard control is GUIDED: set GUIDED, arm, ``MAV_CMD_NAV_TAKEOFF`` (param 7: altitude above
home, metres) and only then stream ``SET_POSITION_TARGET_LOCAL_NED`` (a landed Copter ignores
position targets). Hold without a pilot is BRAKE (LOITER would take throttle from the RC).

Parameters are C-cast (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``). Limits: ``WPNAV_*`` in
cm/s and cm/s² (converted to m), ``GUID_TIMEOUT`` in s, see :mod:`vehicles.limits`. The estimator
report is ``EKF_STATUS_REPORT`` (ArduPilot refuses ESTIMATOR_STATUS: "No ap_message for mavlink
id (230)"). Geofence (AC_Fence): ``FENCE_TYPE`` bitmask (1 max altitude, 2 circle, 4 polygon,
8 min altitude), ``FENCE_ALT_MAX`` (m above home), ``FENCE_ACTION`` (Copter: 0 report only,
1 RTL or land, 2 always land, 3 SmartRTL or RTL or land, 4 brake or land, 5 SmartRTL or land),
and ``FENCE_ENABLE`` set last.
"""

from __future__ import annotations

from vehicles.autopilots.base import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Autopilot, Commander
from vehicles.limits import VehicleLimits
from vehicles.link import mavlink

#: field -> (parameter, factor to SI)
LIMIT_SOURCES = {"horizontal_speed": ("WPNAV_SPEED", 0.01), "climb_speed": ("WPNAV_SPEED_UP", 0.01),
                 "descent_speed": ("WPNAV_SPEED_DN", 0.01),
                 "horizontal_acceleration": ("WPNAV_ACCEL", 0.01),
                 "up_acceleration": ("WPNAV_ACCEL_Z", 0.01),
                 "down_acceleration": ("WPNAV_ACCEL_Z", 0.01),
                 "offboard_timeout": ("GUID_TIMEOUT", 1.0)}
FENCE_TYPE_ALT_MAX = 1
FENCE_TYPE_POLYGON = 4
MSG_ID_ESTIMATOR_STATUS = 230
MSG_ID_EKF_STATUS_REPORT = 193

COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
                20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW",
                24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}
MODES = {name: number for number, name in COPTER_MODES.items()}
GUIDED = 4


class ArduPilot(Autopilot):
    name = "ardupilot"
    dialect = "ardupilotmega"
    offboard_mode = "GUIDED"
    hold_mode = "BRAKE"
    land_mode = "LAND"
    rtl_mode = "RTL"
    stream_before_offboard = 0.0
    takeoff_by_setpoints = False
    param_encoding = "c_cast"
    limit_parameters = tuple(dict.fromkeys(p for p, _ in LIMIT_SOURCES.values()))
    fence_actions = {"report": 0, "rtl": 1, "land": 2, "hold": 4}

    def decode_mode(self, base_mode: int, custom_mode: int) -> tuple[str, bool]:
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN", False
        return COPTER_MODES.get(custom_mode, f"MODE{custom_mode}"), custom_mode == GUIDED

    def mode_params(self, mode: str) -> tuple[float, ...]:
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MODES[mode]))

    def takeoff(self, cmd: Commander, altitude_above_home: float, home_amsl: float) -> None:
        # a lost ack and a re-sent NAV_TAKEOFF is FAILED ("already flying"): the landed state
        # (EXTENDED_SYS_STATE TAKEOFF / IN_AIR) says whether the first one worked
        cmd.require(mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, altitude_above_home),
                    what="takeoff", timeout=2.0,
                    confirm=cmd.confirm_state(lambda st: int(st.landed) in (2, 3),
                                              stamp="landed_time"))

    def limits_from_parameters(self, params: dict[str, float]) -> VehicleLimits:
        """cm/s and cm/s² -> m/s and m/s²; ``WPNAV_ACCEL_Z`` bounds both up and down."""
        values = {f: float(params[p]) * k for f, (p, k) in LIMIT_SOURCES.items()}
        return VehicleLimits(**values, autopilot=self.name,
                             parameters={p: float(params[p]) for p in self.limit_parameters},
                             sources={f: p for f, (p, _) in LIMIT_SOURCES.items()})

    def fence_parameters(self, max_altitude: float, action: str) -> dict[str, float]:
        return {"FENCE_TYPE": float(FENCE_TYPE_ALT_MAX | FENCE_TYPE_POLYGON),
                "FENCE_ALT_MAX": float(max_altitude),
                "FENCE_ACTION": float(self._fence_action(action)),
                "FENCE_ENABLE": 1.0}

    def estimator_message(self) -> str:
        return "EKF_STATUS_REPORT"

    def telemetry_rates(self, rates_hz: dict[int, float]) -> dict[int, float]:
        """EKF_STATUS_REPORT instead of ESTIMATOR_STATUS (which ArduPilot does not send)."""
        out = dict(rates_hz)
        hz = out.pop(MSG_ID_ESTIMATOR_STATUS, None)
        if hz is not None:
            out[MSG_ID_EKF_STATUS_REPORT] = hz
        return out
