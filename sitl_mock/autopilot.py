"""Pick the flavour of mock autopilot: :func:`create_autopilot` (the shared core is
:mod:`sitl_mock.core`, the flavours :mod:`sitl_mock.px4` and :mod:`sitl_mock.ardupilot`)."""

from __future__ import annotations

from collections.abc import Callable

from sitl_mock.ardupilot import DEFAULT_RATES_AP, ArduPilotAutopilot
from sitl_mock.config import REALISM_FEATURES, AutopilotConfig
from sitl_mock.core import FORCE_MAGIC, PHYSICS_HZ, Autopilot, load_dialect
from sitl_mock.faults import LinkConditions
from sitl_mock.modes import AP_MODES, PX4_MODES
from sitl_mock.physics import GRAVITY
from sitl_mock.px4 import DEFAULT_RATES_PX4, PX4Autopilot

FLAVOURS: dict[str, type[Autopilot]] = {"px4": PX4Autopilot, "ardupilot": ArduPilotAutopilot}


def create_autopilot(cfg: AutopilotConfig, transmit: Callable[[bytes], None],
                     conditions: LinkConditions | None = None,
                     setpoint_hook: Callable[[int, bool], None] | None = None) -> Autopilot:
    """The vehicle of ``cfg.autopilot`` (raises ValueError for a bad configuration)."""
    return FLAVOURS[cfg.autopilot](cfg, transmit, conditions, setpoint_hook)


def streamable(autopilot: str) -> tuple[str, ...]:
    """Messages ``--rate NAME=HZ`` can set for a flavour."""
    return tuple(DEFAULT_RATES_PX4 if autopilot == "px4" else DEFAULT_RATES_AP)


STREAMABLE = tuple(dict.fromkeys(tuple(DEFAULT_RATES_PX4) + tuple(DEFAULT_RATES_AP)))

__all__ = ["Autopilot", "AutopilotConfig", "create_autopilot", "streamable", "STREAMABLE",
           "load_dialect", "GRAVITY", "PX4_MODES", "AP_MODES", "PHYSICS_HZ", "FORCE_MAGIC",
           "REALISM_FEATURES", "PX4Autopilot", "ArduPilotAutopilot"]
