"""What a vehicle will fly: its own speed, acceleration and offboard-timeout limits, in SI.

Each flavour (:mod:`vehicles.autopilots`) names the parameters that bound an offboard/guided
flight and converts them (:meth:`Autopilot.limits_from_parameters`); the driver reads them
with ``PARAM_REQUEST_READ`` (:meth:`vehicles.driver.VehicleDriver.read_limits`).

PX4 (mc_pos_control / commander parameter definitions; defaults as of v1.14–1.16):

=============================  ================  ==========
``MPC_XY_VEL_MAX``             horizontal speed  12 m/s
``MPC_Z_VEL_MAX_UP``           climb speed       3 m/s
``MPC_Z_VEL_MAX_DN``           descent speed     1.5 m/s
``MPC_ACC_HOR_MAX``            horizontal acc.   5 m/s²
``MPC_ACC_UP_MAX``             upward acc.       4 m/s²
``MPC_ACC_DOWN_MAX``           downward acc.     3 m/s²
``COM_OF_LOSS_T``              offboard timeout  1 s
=============================  ================  ==========

ArduCopter (AC_WPNav / Copter parameters; GUIDED flies through the position controller with
the waypoint-navigation limits):

=============================  ================  ==========================
``WPNAV_SPEED``                horizontal speed  1000 cm/s
``WPNAV_SPEED_UP``             climb speed       250 cm/s
``WPNAV_SPEED_DN``             descent speed     150 cm/s
``WPNAV_ACCEL``                horizontal acc.   250 cm/s²
``WPNAV_ACCEL_Z``              vertical acc.     100 cm/s² (up and down)
``GUID_TIMEOUT``               guided timeout    3 s
=============================  ================  ==========================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class VehicleLimits:
    """A vehicle's own limits, SI units (m/s, m/s², s), all positive.

    ``parameters`` keeps the raw values read (autopilot units) so a refusal can name the
    parameter and its value; :meth:`source_of` says which parameter bounds a field.
    """

    horizontal_speed: float
    climb_speed: float
    descent_speed: float
    horizontal_acceleration: float
    up_acceleration: float
    down_acceleration: float
    offboard_timeout: float
    autopilot: str = ""
    parameters: dict[str, float] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("horizontal_speed", "climb_speed", "descent_speed",
                     "horizontal_acceleration", "up_acceleration", "down_acceleration",
                     "offboard_timeout"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                src = self.sources.get(name, name)
                raise ValueError(f"{src} = {self.parameters.get(src, value)!r} does not give a "
                                 f"positive {name.replace('_', ' ')}")

    def source_of(self, field_name: str) -> str:
        """The parameter behind a field (PX4 ``descent_speed``: ``MPC_Z_VEL_MAX_DN``)."""
        return self.sources.get(field_name, field_name)

    def describe(self, field_name: str) -> str:
        """``"MPC_Z_VEL_MAX_DN = 1.5 (1.50 m/s)"`` for refusals."""
        src = self.source_of(field_name)
        raw = self.parameters.get(src)
        value = getattr(self, field_name)
        unit = "s" if field_name == "offboard_timeout" else (
            "m/s²" if "acceleration" in field_name else "m/s")
        return f"{src} = {raw:g} ({value:.2f} {unit})" if raw is not None else \
            f"{field_name} {value:.2f} {unit}"

    def as_dict(self) -> dict[str, Any]:
        return {"horizontal_speed": self.horizontal_speed, "climb_speed": self.climb_speed,
                "descent_speed": self.descent_speed,
                "horizontal_acceleration": self.horizontal_acceleration,
                "up_acceleration": self.up_acceleration,
                "down_acceleration": self.down_acceleration,
                "offboard_timeout": self.offboard_timeout, "autopilot": self.autopilot,
                "parameters": dict(self.parameters)}
