"""What a vehicle will fly: its own speed, acceleration, yaw and offboard-timeout limits, in SI.

The one limits model of the project: each flavour (:mod:`vehicles.autopilots`) names the
parameters that bound an offboard/guided flight and converts them
(:meth:`Autopilot.limits_from_parameters`); the driver reads them with ``PARAM_REQUEST_READ``
(:meth:`vehicles.driver.VehicleDriver.read_limits`); the executor's plan gate compares a plan
with them and caps the replanner at them (:meth:`VehicleLimits.caps`). Nothing outside
:mod:`vehicles.autopilots` knows a parameter name: a refusal takes it from :attr:`sources`.

Fields (SI): ``horizontal_speed`` bounds ‖(v_x, v_y)‖, ``up_speed``/``down_speed`` the climb
and descent, ``horizontal_accel`` ‖(a_x, a_y)‖, ``up_accel``/``down_accel``; ``yaw_rate``
(rad/s) and ``yaw_accel`` (rad/s²) bound the heading the vehicle follows in offboard/guided
(None: the autopilot sets no bound); ``auto_yaw_rate`` is the autopilot's own heading slew in
its automatic modes (hold, missions), shown but not a bound on an offboard plan.
``offboard_timeout`` is how long the vehicle waits without setpoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

#: field -> (unit, what it bounds) for messages
FIELDS = {"horizontal_speed": ("m/s", "horizontal speed"), "up_speed": ("m/s", "climb rate"),
          "down_speed": ("m/s", "descent rate"),
          "horizontal_accel": ("m/s²", "horizontal acceleration"),
          "up_accel": ("m/s²", "upward acceleration"),
          "down_accel": ("m/s²", "downward acceleration"),
          "yaw_rate": ("°/s", "yaw rate"), "yaw_accel": ("°/s²", "yaw acceleration"),
          "auto_yaw_rate": ("°/s", "yaw rate in automatic modes"),
          "offboard_timeout": ("s", "offboard timeout")}
REQUIRED = ("horizontal_speed", "up_speed", "down_speed", "horizontal_accel", "up_accel",
            "down_accel", "offboard_timeout")
ANGULAR = ("yaw_rate", "yaw_accel", "auto_yaw_rate")


@dataclass(frozen=True)
class VehicleLimits:
    """A vehicle's own limits, SI units (m/s, m/s², rad/s, rad/s², s), all positive.

    ``parameters`` keeps the raw values read (autopilot units) so a refusal can name the
    parameter and its value; ``sources`` maps each field to its parameter (:meth:`source_of`).
    An angular field is None when the autopilot sets no bound (ArduCopter ``ATC_RATE_Y_MAX``
    0) or the parameter was not reported.
    """

    horizontal_speed: float
    up_speed: float
    down_speed: float
    horizontal_accel: float
    up_accel: float
    down_accel: float
    offboard_timeout: float
    autopilot: str = ""
    parameters: dict[str, float] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    yaw_rate: float | None = None
    yaw_accel: float | None = None
    auto_yaw_rate: float | None = None

    def __post_init__(self) -> None:
        for name in REQUIRED + ANGULAR:
            value = getattr(self, name)
            if value is None and name in ANGULAR:
                continue
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                src = self.sources.get(name, name)
                raise ValueError(f"{src} = {self.parameters.get(src, value)!r} does not give a "
                                 f"positive {FIELDS[name][1]}")

    def source_of(self, field_name: str) -> str:
        """The parameter behind a field (PX4 ``down_speed``: ``MPC_Z_VEL_MAX_DN``)."""
        return self.sources.get(field_name, field_name)

    def display(self, field_name: str) -> float:
        """The field in the unit of its messages (degrees for the angular ones)."""
        value = getattr(self, field_name)
        return math.degrees(value) if field_name in ANGULAR else float(value)

    def describe(self, field_name: str | None = None) -> str:
        """``"MPC_Z_VEL_MAX_DN = 1.5 (1.50 m/s)"`` for one field (refusals), or every known
        limit, comma-separated (the preflight's event)."""
        if field_name is None:
            parts = [self.describe(f) for f in FIELDS
                     if getattr(self, f) is not None or f in self.sources]
            return ", ".join(dict.fromkeys(parts)) or "none"
        src = self.source_of(field_name)
        raw = self.parameters.get(src)
        unit = FIELDS[field_name][0]
        value = getattr(self, field_name)
        if value is None:
            return f"{src} = {raw:g} (no limit)" if raw is not None else f"{field_name}: none"
        shown = self.display(field_name)
        return f"{src} = {raw:g} ({shown:.2f} {unit})" if raw is not None else \
            f"{field_name} {shown:.2f} {unit}"

    def caps(self) -> dict[str, float]:
        """The six translational limits as plain numbers, keyed as
        ``planning.replan.AutopilotLimits`` takes them (``Replanner.set_caps``)."""
        return {f: float(getattr(self, f)) for f in REQUIRED if f != "offboard_timeout"}

    @property
    def names(self) -> dict[str, str]:
        """Field -> parameter (the same as :attr:`sources`)."""
        return dict(self.sources)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {f: getattr(self, f) for f in FIELDS}
        out.update(autopilot=self.autopilot, parameters=dict(self.parameters),
                   sources=dict(self.sources))
        return out
