"""PX4 quirks: custom-mode encoding, offboard entry, takeoff.

PX4 packs its mode into ``custom_mode`` as bytes: main mode in bits 16–23, sub mode in 24–31
(``px4_custom_mode``). ``MAV_CMD_DO_SET_MODE`` takes (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main,
sub). Offboard (main 6) is accepted only while setpoints stream (PX4 wants > 2 Hz for > 0.5 s;
we stream at 1/Ts for ≥ 1 s first) and is left by PX4's offboard-loss failsafe when they stop.
Hold is AUTO.LOITER (main 4, sub 3). ``MAV_CMD_NAV_TAKEOFF`` takes an AMSL altitude (param 7),
but in offboard a landed, armed PX4 simply climbs along the setpoints.

Parameters are encoded byte-wise (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``). Limits:
``MPC_*`` (m/s, m/s²), ``COM_OF_LOSS_T`` (s), ``MC_YAWRATE_MAX`` (deg/s), see
:mod:`vehicles.limits`. Geofence
(navigator/geofence_params.c): the uploaded polygon is used as it is, ``GF_MAX_VER_DIST`` (m
above home, 0 = off) caps the altitude and ``GF_ACTION`` says what a breach does (0 none,
1 warning, 2 Hold mode — the default, 3 Return, 4 Terminate, 5 Land). Link-loss failsafe
(:mod:`vehicles.failsafe`): ``NAV_DLL_ACT`` after ``COM_DL_LOSS_T`` without a GCS heartbeat,
``COM_OBL_RC_ACT`` after ``COM_OF_LOSS_T`` without setpoints.
"""

from __future__ import annotations

import math
from typing import Any

from vehicles.autopilots.base import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Autopilot, Commander
from vehicles.failsafe import LinkLossFailsafe
from vehicles.link import mavlink
from vehicles.state import PREARM_CHECK, prearm_verdict_due

DEG = math.pi / 180.0
#: limits field -> (parameter, factor to SI); MPC_* in m/s and m/s², COM_OF_LOSS_T in s, the
#: yaw rates in deg/s. Offboard setpoints go straight to the position controller (no flight
#: task), so their heading is bounded only by the rate controller's MC_YAWRATE_MAX (200 deg/s;
#: AttitudeControl's rate limit); MPC_YAWRAUTO_MAX (60 deg/s) slews the heading of the
#: automatic modes (FlightTaskAuto, GotoControl), not of an offboard plan. PX4 takes both yaw
#: and yaw_rate of SET_POSITION_TARGET_LOCAL_NED (mavlink_receiver, type-mask bits 1024/2048)
#: as trajectory_setpoint yaw / yawspeed: rate_sp = MC_YAW_P·Δψ + yawspeed (MC_YAW_WEIGHT is
#: compensated in the gain). No parameter bounds ψ̈: the heading lags by about
#: τ_r·ψ̈ / MC_YAW_P, τ_r the airframe's yaw-rate response (SIH: 0.4 s, so 60°/s² lags ~9°)
LIMIT_SOURCES = {"horizontal_speed": ("MPC_XY_VEL_MAX", 1.0),
                 "up_speed": ("MPC_Z_VEL_MAX_UP", 1.0), "down_speed": ("MPC_Z_VEL_MAX_DN", 1.0),
                 "horizontal_accel": ("MPC_ACC_HOR_MAX", 1.0),
                 "up_accel": ("MPC_ACC_UP_MAX", 1.0), "down_accel": ("MPC_ACC_DOWN_MAX", 1.0),
                 "offboard_timeout": ("COM_OF_LOSS_T", 1.0),
                 "yaw_rate": ("MC_YAWRATE_MAX", DEG)}
OPTIONAL_LIMIT_SOURCES = {"auto_yaw_rate": ("MPC_YAWRAUTO_MAX", DEG)}

# ---- link-loss failsafe (PX4 commander: Failsafe::fromNavDllOrRclActParam and
# fromOffboardLossActParam in failsafe.cpp, parameter definitions in commander_params) ----
#: NAV_DLL_ACT ("GCS connection loss failsafe mode", after COM_DL_LOSS_T): value -> action
NAV_DLL_ACT = {
    0: ("none", "disabled: PX4 does nothing when the ground station falls silent (the default)"),
    1: ("hold", "Hold mode: it stops and hovers where it is"),
    2: ("rtl", "Return mode: it climbs to RTL_RETURN_ALT, flies home and lands"),
    3: ("land", "Land mode: it lands where it is"),
    5: ("terminate", "Terminate: motors off, it falls (a parachute, if any, opens)"),
    6: ("disarm", "Disarm (lockdown): motors off at once, in the air too"),
}
#: COM_OBL_RC_ACT ("offboard loss failsafe mode", after COM_OF_LOSS_T without setpoints)
COM_OBL_RC_ACT = {
    0: ("position", "Position mode (the default); without RC sticks real PX4 was seen to hover "
                    "and slowly descend"),
    1: ("altitude", "Altitude mode (holds altitude, not position; meant for RC sticks)"),
    2: ("stabilized", "Stabilized mode (attitude only; meant for RC sticks)"),
    3: ("rtl", "Return mode: climbs to RTL_RETURN_ALT, flies home, lands"),
    4: ("land", "Land mode: lands where it is"),
    5: ("hold", "Hold mode: stops and hovers where it is"),
    6: ("terminate", "Terminate: motors off, it falls"),
    7: ("disarm", "Disarm: motors off at once"),
}
#: LINK_LOSS_ACTIONS -> (NAV_DLL_ACT, COM_OBL_RC_ACT)
FAILSAFE_SETTINGS = {"hold": (1, 5), "rtl": (2, 3), "land": (3, 4)}
COM_DL_LOSS_T_RANGE = (5, 300)  # s, integer (commander_params)

MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
              7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                  8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF"}
MAIN_OFFBOARD = 6
MAIN_AUTO = 4

MODES: dict[str, tuple[int, int]] = {name: (main, 0) for main, name in MAIN_MODES.items()}
MODES.update({f"AUTO.{name}": (MAIN_AUTO, sub) for sub, name in AUTO_SUB_MODES.items()})


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """custom_mode = main << 16 | sub << 24."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class PX4(Autopilot):
    name = "px4"
    dialect = "common"
    offboard_mode = "OFFBOARD"
    hold_mode = "AUTO.LOITER"
    land_mode = "AUTO.LAND"
    rtl_mode = "AUTO.RTL"
    stream_before_offboard = 1.0
    takeoff_by_setpoints = True
    param_encoding = "bytewise"
    limit_sources = LIMIT_SOURCES
    #: MAV_SYS_ID (mavlink_params.c, 1..250; read at boot: a change needs a reboot)
    sysid_parameters = ("MAV_SYS_ID",)
    sysid_range = (1, 250)
    optional_limit_sources = OPTIONAL_LIMIT_SOURCES
    fence_actions = {"report": 1, "hold": 2, "rtl": 3, "land": 5}
    text_mode_aliases = {"HOLD": "AUTO.LOITER", "LOITER": "AUTO.LOITER", "LAND": "AUTO.LAND",
                         "RTL": "AUTO.RTL", "TAKEOFF": "AUTO.TAKEOFF", "MISSION": "AUTO.MISSION",
                         "OFFBOARD": "OFFBOARD"}

    def decode_mode(self, base_mode: int, custom_mode: int) -> tuple[str, bool]:
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN", False
        main, sub = decode_custom_mode(custom_mode)
        name = MAIN_MODES.get(main, f"MAIN{main}")
        if main == MAIN_AUTO:
            name = f"AUTO.{AUTO_SUB_MODES.get(sub, f'SUB{sub}')}"
        return name, main == MAIN_OFFBOARD

    def mode_params(self, mode: str) -> tuple[float, ...]:
        main, sub = MODES[mode]
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))

    def takeoff(self, cmd: Commander, altitude_above_home: float, home_amsl: float) -> None:
        cmd.require(mavlink.MAV_CMD_NAV_TAKEOFF,
                    (-1, 0, 0, math.nan, math.nan, math.nan, home_amsl + altitude_above_home),
                    what="takeoff",
                    confirm=cmd.confirm_state(lambda st: st.mode == "AUTO.TAKEOFF"))

    ceiling_parameter = "GF_MAX_VER_DIST"

    def fence_parameters(self, max_altitude: float, action: str) -> dict[str, float]:
        return {"GF_MAX_VER_DIST": float(max_altitude),
                "GF_ACTION": float(self._fence_action(action))}

    def prearm_problem(self, vehicle_id: str, state: Any) -> str | None:
        """PX4 sets ``MAV_SYS_STATUS_PREARM_CHECK`` in SYS_STATUS's health mask when its
        health and arming checks let it arm in the current mode (``can_arm_mode_flags`` of
        the nav state; it never sets the present/enabled bits). The verdict is for the mode
        it is in: in Hold (AUTO.LOITER, where PX4 boots and returns after a landing, and which
        needs what an offboard flight needs: a global position and home) a clear bit is PX4's
        own "cannot arm" (the reason is in its events / STATUSTEXT); in another mode
        (OFFBOARD without a setpoint stream, as PX4 reports after an offboard flight's
        auto-disarm; a manual mode without RC) it says nothing about the flight, which enters
        Hold or OFFBOARD with its stream before it arms."""
        if not self.prearm_refused(state) or not prearm_verdict_due(state):
            return None  # it can arm, says nothing, or reported before the estimate was good
        why = self._recent_text(state, "Preflight", "Arming denied", "Prearm", "Pre-arm")
        return (f"{vehicle_id}: PX4 reports it cannot arm in {state.mode} (SYS_STATUS "
                f"pre-arm check not passed" + (f": {why}" if why else "") + ")")

    def prearm_refused(self, state: Any) -> bool:
        health = state.sensors_health
        return health is not None and not health & PREARM_CHECK and state.mode == self.hold_mode

    failsafe_parameters = ("NAV_DLL_ACT", "COM_DL_LOSS_T", "COM_FAIL_ACT_T", "COM_OBL_RC_ACT",
                           "COM_OF_LOSS_T")

    def failsafe_from_parameters(self, params: dict[str, float]) -> LinkLossFailsafe:
        dll = int(params["NAV_DLL_ACT"])
        obl = int(params["COM_OBL_RC_ACT"])
        gcs, gcs_text = NAV_DLL_ACT.get(dll, ("unknown", f"value {dll} is not documented"))
        off, off_text = COM_OBL_RC_ACT.get(obl, ("unknown", f"value {obl} is not documented"))
        delay = float(params["COM_FAIL_ACT_T"])
        return LinkLossFailsafe(
            self.name, gcs, float(params["COM_DL_LOSS_T"]), off, float(params["COM_OF_LOSS_T"]),
            {k: float(params[k]) for k in self.failsafe_parameters},
            {"NAV_DLL_ACT": gcs_text,
             "COM_DL_LOSS_T": "seconds without a ground-station heartbeat before NAV_DLL_ACT",
             "COM_FAIL_ACT_T": f"the vehicle holds {delay:g} s before a failsafe action "
                               f"(a pilot could take over meanwhile)",
             "COM_OBL_RC_ACT": off_text,
             "COM_OF_LOSS_T": "seconds without offboard setpoints before COM_OBL_RC_ACT"},
            ignored_in=("AUTO.LAND", "AUTO.PRECLAND"))

    def failsafe_settings(self, action: str, gcs_timeout: float | None,
                          current: dict[str, float]) -> dict[str, float]:
        try:
            dll, obl = FAILSAFE_SETTINGS[action]
        except KeyError:
            raise ValueError(f"link-loss action {action!r}: use one of "
                             f"{', '.join(FAILSAFE_SETTINGS)}") from None
        out = {"NAV_DLL_ACT": float(dll), "COM_OBL_RC_ACT": float(obl)}
        if gcs_timeout is not None:
            lo, hi = COM_DL_LOSS_T_RANGE
            if not (math.isfinite(gcs_timeout) and lo <= round(gcs_timeout) <= hi):
                raise ValueError(f"COM_DL_LOSS_T: {gcs_timeout:g} s is outside PX4's "
                                 f"{lo}..{hi} s")
            out["COM_DL_LOSS_T"] = float(round(gcs_timeout))
        return out
