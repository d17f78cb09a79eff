"""The MAVLink 2 dialects (pymavlink, ``MAVLINK20``) and the ground station's own ids."""

from __future__ import annotations

import os
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vehicles.link.addresses import LinkError  # noqa: E402

GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1


def _is_vehicle(msg: Any) -> bool:
    return (msg.type != mavlink.MAV_TYPE_GCS
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


def dialect_module(name: str) -> Any:
    """The pymavlink module of dialect ``name`` (``common`` or ``ardupilotmega``)."""
    if name == "common":
        return mavlink
    if name == "ardupilotmega":
        from pymavlink.dialects.v20 import ardupilotmega
        return ardupilotmega
    raise LinkError(f"unknown MAVLink dialect {name!r}")
