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
and ``FENCE_ENABLE`` set last. Link-loss failsafe (:mod:`vehicles.failsafe`): ``FS_GCS_ENABLE``
after ``FS_GCS_TIMEOUT``, with the exceptions of ``FS_OPTIONS``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from vehicles.autopilots.base import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Autopilot, Commander
from vehicles.failsafe import LinkLossFailsafe
from vehicles.limits import VehicleLimits
from vehicles.link import mavlink
from vehicles.state import PREARM_CHECK, prearm_verdict_due

DEG = math.pi / 180.0
#: field -> (parameter, factor to SI): WPNAV_* in cm/s and cm/s² (WPNAV_ACCEL_Z both ways),
#: GUID_TIMEOUT in s. Heading (AC_AttitudeControl): GUIDED given a yaw and a yaw rate
#: (SET_POSITION_TARGET_LOCAL_NED with neither ignored) runs AutoYaw ANGLE_RATE — the target
#: heading integrates the rate between setpoints — and input_thrust_vector_heading_rad clamps
#: the rate feed-forward and the shaped angular velocity to get_slew_yaw_max_degs() =
#: min(ATC_SLEW_YAW / 100, ATC_RATE_Y_MAX if > 0) deg/s (6000 cdeg/s, 0 by default: 60°/s),
#: shapes it with ATC_ACCEL_Y_MAX (27000 cdeg/s²; 0 disables the shaping) and closes the
#: heading error with the time constant ATC_INPUT_TC (0.15 s). The yaw-rate bound is
#: therefore the smaller of the two (:meth:`ArduPilot.limits_from_parameters`)
LIMIT_SOURCES = {"horizontal_speed": ("WPNAV_SPEED", 0.01), "up_speed": ("WPNAV_SPEED_UP", 0.01),
                 "down_speed": ("WPNAV_SPEED_DN", 0.01),
                 "horizontal_accel": ("WPNAV_ACCEL", 0.01),
                 "up_accel": ("WPNAV_ACCEL_Z", 0.01), "down_accel": ("WPNAV_ACCEL_Z", 0.01),
                 "offboard_timeout": ("GUID_TIMEOUT", 1.0),
                 "yaw_rate": ("ATC_RATE_Y_MAX", DEG), "yaw_accel": ("ATC_ACCEL_Y_MAX", DEG / 100)}
OPTIONAL_LIMIT_SOURCES = {"auto_yaw_rate": ("ATC_SLEW_YAW", DEG / 100)}
FENCE_TYPE_ALT_MAX = 1
FENCE_TYPE_POLYGON = 4
MSG_ID_ESTIMATOR_STATUS = 230
MSG_ID_EKF_STATUS_REPORT = 193

# ---- link-loss failsafe (ArduCopter Parameters.cpp FS_GCS_ENABLE / FS_GCS_TIMEOUT /
# FS_OPTIONS, events.cpp Copter::failsafe_gcs_on_event and do_failsafe_action) -------------
#: FS_GCS_ENABLE (after FS_GCS_TIMEOUT without a heartbeat from MAV_GCS_SYSID): value -> action
FS_GCS_ENABLE = {
    0: ("none", "disabled: ArduCopter does nothing when the ground station falls silent (the "
                "default)"),
    1: ("rtl", "RTL: it climbs to RTL_ALT, returns home and lands (Land if RTL is refused)"),
    2: ("rtl", "RTL (its old 'continue the mission in Auto' is FS_OPTIONS bit 1 since 4.0)"),
    3: ("smart_rtl", "SmartRTL back along its path, else RTL, else Land"),
    4: ("smart_rtl", "SmartRTL back along its path, else Land"),
    5: ("land", "Land where it is"),
    6: ("rtl", "Auto from the mission's DO_LAND_START, else RTL"),
    7: ("hold", "Brake: it stops and hovers where it is (Land if Brake is refused)"),
}
#: FS_OPTIONS bits (ParametersG2): bit -> what it does
FS_OPTIONS_BITS = {
    1: "continue in Auto on RC failsafe", 2: "continue in Auto on GCS failsafe",
    4: "continue in Guided on RC failsafe", 8: "continue a landing on any failsafe",
    16: "continue in pilot controlled modes (Stabilize, AltHold, Loiter, PosHold, Brake...) on "
        "GCS failsafe", 32: "release the gripper",
}
FS_OPTION_CONTINUE_LANDING = 8
FS_OPTION_GCS_CONTINUE_PILOT_CONTROL = 16
#: modes that are not ``is_autopilot()`` (ArduCopter mode.h): "pilot controlled" for FS_OPTIONS
PILOT_CONTROLLED_MODES = ("STABILIZE", "ACRO", "ALT_HOLD", "LOITER", "POSHOLD", "BRAKE", "SPORT",
                          "DRIFT", "FLOWHOLD", "ZIGZAG", "AUTOTUNE", "THROW")
#: LINK_LOSS_ACTIONS -> FS_GCS_ENABLE
FAILSAFE_SETTINGS = {"hold": 7, "rtl": 1, "land": 5}
FS_GCS_TIMEOUT_RANGE = (2.0, 120.0)  # s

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
    limit_sources = LIMIT_SOURCES
    #: ArduPilot master renamed SYSID_THISMAV to MAV_SYSID (GCS.cpp "_SYSID" in the MAV_
    #: group; Parameters.cpp converts the old value once): a vehicle reports one or the other,
    #: and ignores the name it does not have. 1..255; used from the next boot
    sysid_parameters = ("MAV_SYSID", "SYSID_THISMAV")
    sysid_range = (1, 255)
    optional_limit_sources = OPTIONAL_LIMIT_SOURCES
    zero_is_unlimited = frozenset({"yaw_rate", "yaw_accel"})
    fence_actions = {"report": 0, "rtl": 1, "land": 2, "hold": 4}

    def limits_from_parameters(self, params: dict[str, float]) -> VehicleLimits:
        """As :meth:`Autopilot.limits_from_parameters`, with the yaw-rate bound GUIDED really
        applies: min(ATC_SLEW_YAW / 100, ATC_RATE_Y_MAX if > 0) deg/s, named after the
        parameter that binds (ATC_SLEW_YAW when ATC_RATE_Y_MAX is 0, the default)."""
        lim = super().limits_from_parameters(params)
        slew_name, factor = OPTIONAL_LIMIT_SOURCES["auto_yaw_rate"]
        slew = params.get(slew_name)
        if slew is None or not float(slew) > 0:
            return lim
        slew_si = float(slew) * factor
        if lim.yaw_rate is not None and lim.yaw_rate <= slew_si:
            return lim
        return replace(lim, yaw_rate=slew_si, sources={**lim.sources, "yaw_rate": slew_name},
                       parameters={**lim.parameters, slew_name: float(slew)})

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

    ceiling_parameter = "FENCE_ALT_MAX"

    def fence_parameters(self, max_altitude: float, action: str) -> dict[str, float]:
        return {"FENCE_TYPE": float(FENCE_TYPE_ALT_MAX | FENCE_TYPE_POLYGON),
                "FENCE_ALT_MAX": float(max_altitude),
                "FENCE_ACTION": float(self._fence_action(action)),
                "FENCE_ENABLE": 1.0}

    failsafe_parameters = ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_OPTIONS", "GUID_TIMEOUT")

    def failsafe_from_parameters(self, params: dict[str, float]) -> LinkLossFailsafe:
        enable = int(params["FS_GCS_ENABLE"])
        options = int(params["FS_OPTIONS"])
        gcs, gcs_text = FS_GCS_ENABLE.get(enable, ("rtl", f"value {enable} is not documented "
                                                          f"(ArduCopter falls back to RTL)"))
        bits = [text for bit, text in FS_OPTIONS_BITS.items() if options & bit]
        ignored: tuple[str, ...] = ()
        if options & FS_OPTION_CONTINUE_LANDING:
            ignored += ("LAND",)
        if options & FS_OPTION_GCS_CONTINUE_PILOT_CONTROL:
            ignored += PILOT_CONTROLLED_MODES
        guid = float(params["GUID_TIMEOUT"])
        return LinkLossFailsafe(
            self.name, gcs, float(params["FS_GCS_TIMEOUT"]), "hold", guid,
            {k: float(params[k]) for k in self.failsafe_parameters},
            {"FS_GCS_ENABLE": gcs_text,
             "FS_GCS_TIMEOUT": "seconds without a ground-station heartbeat before FS_GCS_ENABLE",
             "FS_OPTIONS": "; ".join(bits) if bits else "no exceptions",
             "GUID_TIMEOUT": f"GUIDED stops velocity/acceleration targets {guid:g} s after the "
                             f"last one and holds position (no other action)"},
            ignored_in=ignored)

    def failsafe_settings(self, action: str, gcs_timeout: float | None,
                          current: dict[str, float]) -> dict[str, float]:
        """FS_GCS_ENABLE for ``action``, and FS_OPTIONS with bit 3 set (a landing in progress —
        the flight's own, or its interrupt's — is not turned into an RTL) and bit 4 cleared
        (no pilot: the default 16 would keep a vehicle the executor holds in BRAKE hovering
        for good when the ground station dies)."""
        try:
            enable = FAILSAFE_SETTINGS[action]
        except KeyError:
            raise ValueError(f"link-loss action {action!r}: use one of "
                             f"{', '.join(FAILSAFE_SETTINGS)}") from None
        options = int(current.get("FS_OPTIONS", 0))
        options = (options | FS_OPTION_CONTINUE_LANDING) & ~FS_OPTION_GCS_CONTINUE_PILOT_CONTROL
        out = {"FS_OPTIONS": float(options)}
        if gcs_timeout is not None:
            lo, hi = FS_GCS_TIMEOUT_RANGE
            if not (math.isfinite(gcs_timeout) and lo <= gcs_timeout <= hi):
                raise ValueError(f"FS_GCS_TIMEOUT: {gcs_timeout:g} s is outside ArduCopter's "
                                 f"{lo:g}..{hi:g} s")
            out["FS_GCS_TIMEOUT"] = float(gcs_timeout)
        out["FS_GCS_ENABLE"] = float(enable)  # last: the options are in place when it acts
        return out

    def prearm_problem(self, vehicle_id: str, state: Any) -> str | None:
        """ArduPilot (GCS.cpp) marks ``MAV_SYS_STATUS_PREARM_CHECK`` present, enabled when any
        ARMING_CHECK is on, and healthy when armed or its pre-arm checks pass (run at 1 Hz,
        reasons as "PreArm: ..." STATUSTEXTs); not enabled: it does not check."""
        if not self.prearm_refused(state) or not prearm_verdict_due(state):
            return None  # it can arm, does not check, or reported before the estimate was good
        why = self._recent_text(state, "PreArm", "Arm:")
        return (f"{vehicle_id}: ArduPilot's pre-arm checks fail (SYS_STATUS"
                + (f": {why}" if why else "; its PreArm: messages say why") + ")")

    def prearm_refused(self, state: Any) -> bool:
        enabled, health = state.sensors_enabled, state.sensors_health
        return enabled is not None and health is not None and bool(enabled & PREARM_CHECK) \
            and not health & PREARM_CHECK

    def telemetry_rates(self, rates_hz: dict[int, float]) -> dict[int, float]:
        """EKF_STATUS_REPORT instead of ESTIMATOR_STATUS (which ArduPilot does not send)."""
        out = dict(rates_hz)
        hz = out.pop(MSG_ID_ESTIMATOR_STATUS, None)
        if hz is not None:
            out[MSG_ID_EKF_STATUS_REPORT] = hz
        return out
