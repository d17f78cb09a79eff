"""Flight-mode encodings on the wire: PX4 custom_mode and ArduPilot Copter mode numbers.

PX4: ``custom_mode = main_mode << 16 | sub_mode << 24`` (px4_custom_mode.h); main modes
MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7; AUTO sub modes
READY 1, TAKEOFF 2, LOITER 3 (Hold), MISSION 4, RTL 5, LAND 6.
ArduPilot Copter: ``custom_mode`` is the mode number (STABILIZE 0, ALT_HOLD 2, GUIDED 4,
LOITER 5, RTL 6, LAND 9, POSHOLD 16, BRAKE 17, ...).
"""

from __future__ import annotations

PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
            "STABILIZED": 7, "RATTITUDE": 8}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
                "FOLLOW_TARGET": 8, "PRECLAND": 9}

#: mock mode name -> (main, sub)
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "ACRO": (5, 0),
    "STABILIZED": (7, 0), "OFFBOARD": (6, 0),
    "READY": (4, 1), "TAKEOFF": (4, 2), "HOLD": (4, 3), "MISSION": (4, 4), "RTL": (4, 5),
    "LAND": (4, 6),
}
_PX4_BY_CODE = {v: k for k, v in PX4_MODES.items()}

#: ArduPilot Copter mode numbers
AP_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
    "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "SMART_RTL": 21,
}


def px4_custom_mode(name: str) -> int:
    main, sub = PX4_MODES[name]
    return (main << 16) | (sub << 24)


def px4_mode_from_main_sub(main: int, sub: int) -> str | None:
    if main != 4:
        sub = 0
    return _PX4_BY_CODE.get((main, sub))
