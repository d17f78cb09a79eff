"""What makes one mock vehicle: :class:`AutopilotConfig` (flavour, home, faults, parameters,
realism features, signing)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from sitl_mock.faults import FaultSchedule
from sitl_mock.physics import QuadParams

#: behaviours of real PX4 a ground station must cope with; ON by default for the PX4 flavour
REALISM_FEATURES = (
    "wander",  # position estimate wanders 0.3-0.4 m in hover; the controller follows it
    "landing_drift",  # after touchdown the estimate drifts (up to 1.2 m vertical, 0.3 m side)
    "fixed_heartbeat",  # HEARTBEAT stays at 1 Hz: SET_MESSAGE_INTERVAL for it is FAILED
    "mode_after_disarm",  # after an auto-disarm following an offboard flight: OFFBOARD again
    "yaw_torque",  # SIH's yaw: a slow rate loop (0.49 s) and a torque bound (6.7 rad/s²)
    "velocity_bias",  # the velocity estimate alone reads 0.3-0.45 m/s off (PX4 SIH's EKF2)
)
#: features a flavour has unless turned off; the others only when turned on (--realism-on)
DEFAULT_REALISM = {"px4": frozenset(REALISM_FEATURES) - {"velocity_bias"},
                   "ardupilot": frozenset()}
#: seconds from boot until the position estimate is valid and the vehicle can arm
DEFAULT_READY_DELAY = {"px4": 7.0, "ardupilot": 3.0}
#: the offboard-loss choices of ``--offboard-loss-action`` -> PX4 COM_OBL_RC_ACT
OFFBOARD_LOSS_ACTIONS = {"position": 0, "altitude": 1, "manual": 2, "stabilized": 2, "rtl": 3,
                         "land": 4, "hold": 5, "terminate": 6, "disarm": 7}


def default_quad(autopilot: str) -> QuadParams:
    """PX4: SIH's quadrotor (linear drag 1.0 /s on every axis). ArduPilot: a quadrotor with the
    lighter drag of ArduPilot's SITL multicopter model (calibrated against ArduCopter's 3 m
    step, see sitl_mock/README.md)."""
    if autopilot == "ardupilot":
        # ATC_INPUT_TC 0.15 s: ArduCopter shapes the attitude target with this time constant
        return QuadParams(drag_xy=0.3, drag_z=0.3, tau_att=0.15, tau_yaw_rate=0.08)
    return QuadParams()


@dataclass
class AutopilotConfig:
    """Everything that makes one vehicle; see ``python -m sitl_mock --help``."""

    sysid: int = 1
    compid: int = 1
    autopilot: str = "px4"  # "px4" | "ardupilot"
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    seed: int = 0
    ready_delay: float | None = None  # None: the flavour's (PX4 7 s, ArduPilot 3 s)
    faults: FaultSchedule = field(default_factory=FaultSchedule)
    rates: dict[str, float] = field(default_factory=dict)  # overrides, Hz
    params: dict[str, float] = field(default_factory=dict)  # overrides by name
    offboard_loss_action: str | None = None  # PX4: a key of OFFBOARD_LOSS_ACTIONS
    battery_percent: float = 100.0
    quad: QuadParams | None = None  # None: the flavour's airframe
    realism: frozenset[str] | None = None  # None: the flavour's default set
    bad_estimate: bool = False  # the estimator reports a bad solution from boot
    signing_key: bytes | None = None  # 32-byte MAVLink 2 secret
    state_file: Path | None = None  # where key and signing timestamp persist
    rtc: bool = True  # a real-time clock moves the signing timestamp to now (as GPS time)

    def __post_init__(self) -> None:
        if self.autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"autopilot must be px4 or ardupilot, not {self.autopilot!r}")
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be in 1..255, not {self.sysid}")
        if self.ready_delay is None:
            self.ready_delay = DEFAULT_READY_DELAY[self.autopilot]
        if not (self.ready_delay >= 0 and math.isfinite(self.ready_delay)):
            raise ValueError(f"ready_delay must be >= 0, not {self.ready_delay}")
        if self.quad is None:
            self.quad = default_quad(self.autopilot)
        if self.realism is None:
            self.realism = DEFAULT_REALISM[self.autopilot]
        unknown = set(self.realism) - set(REALISM_FEATURES)
        if unknown:
            raise ValueError(f"unknown realism feature {sorted(unknown)[0]!r} (one of "
                             f"{', '.join(REALISM_FEATURES)})")
        if self.offboard_loss_action is not None and \
                self.offboard_loss_action not in OFFBOARD_LOSS_ACTIONS:
            raise ValueError("offboard_loss_action must be one of "
                             f"{', '.join(OFFBOARD_LOSS_ACTIONS)}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing_key must be 32 bytes")

    def feature(self, name: str) -> bool:
        assert self.realism is not None
        return name in self.realism
