"""ArduPilot (Copter) quirks: mode numbers, GUIDED entry, takeoff.

ArduCopter's ``custom_mode`` is its flight-mode number (GUIDED = 4, LOITER = 5, RTL = 6,
LAND = 9, BRAKE = 17, ...), set with ``MAV_CMD_DO_SET_MODE`` (CUSTOM_MODE_ENABLED, number).
Offboard control is GUIDED: set GUIDED, arm, ``MAV_CMD_NAV_TAKEOFF`` (param 7: altitude above
home, metres) and only then stream ``SET_POSITION_TARGET_LOCAL_NED`` (a landed Copter ignores
position targets). Hold without a pilot is BRAKE (LOITER would take throttle from the RC).
"""

from __future__ import annotations

from vehicles.autopilots.base import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Autopilot, Commander
from vehicles.link import mavlink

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

    def decode_mode(self, base_mode: int, custom_mode: int) -> tuple[str, bool]:
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN", False
        return COPTER_MODES.get(custom_mode, f"MODE{custom_mode}"), custom_mode == GUIDED

    def mode_params(self, mode: str) -> tuple[float, ...]:
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MODES[mode]))

    def takeoff(self, cmd: Commander, altitude_above_home: float, home_amsl: float) -> None:
        cmd.require(mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, altitude_above_home),
                    what="takeoff", timeout=2.0)
