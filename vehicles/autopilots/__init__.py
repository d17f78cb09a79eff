"""Autopilot flavours: :func:`autopilot_for` maps a mission's ``autopilot`` name to its quirks."""

from __future__ import annotations

from vehicles.autopilots.ardupilot import ArduPilot
from vehicles.autopilots.base import Autopilot, Commander, CommandError, CommandResult
from vehicles.autopilots.px4 import PX4

FLAVOURS: dict[str, type[Autopilot]] = {"px4": PX4, "ardupilot": ArduPilot}


def autopilot_for(name: str) -> Autopilot:
    """The flavour called ``name`` ("px4" or "ardupilot"); KeyError otherwise."""
    return FLAVOURS[name]()


__all__ = ["ArduPilot", "Autopilot", "CommandError", "CommandResult", "Commander", "PX4",
           "autopilot_for"]
