"""What every flavour of mock autopilot shares: time, physics, estimate, telemetry, parameters,
the mission/fence protocol, signing, and the command and setpoint plumbing.

Transport-free: :meth:`Autopilot.handle` takes decoded MAVLink messages (and says whether it
accepted them), :meth:`Autopilot.step` advances simulated time by one physics step
(dt = 1/250 s) and everything the vehicle says goes out through ``transmit(bytes)``. The UDP/TCP
runner (:mod:`sitl_mock.runner`) adds the network, pacing, pinning and link faults.

The flavours (:mod:`sitl_mock.px4`, :mod:`sitl_mock.ardupilot`) implement modes, commands,
failsafes, the controller and their wire quirks; :func:`sitl_mock.autopilot.create_autopilot`
picks one. All times are simulated seconds since boot; ``time_boot_ms`` on the wire is that.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar

from sitl_mock.commander import FORCE_MAGIC, CommanderMixin
from sitl_mock.config import AutopilotConfig
from sitl_mock.controller import AttitudeCommand, Setpoint
from sitl_mock.estimator import EstimatedState, EstimatorError
from sitl_mock.faults import LinkConditions, WindModel
from sitl_mock.fence import LocalFence, MissionProtocol, ProtocolTiming
from sitl_mock.geo import MapProjection
from sitl_mock.messages import MessageMixin
from sitl_mock.params import ParamError, ParamSpec, ParamTable
from sitl_mock.physics import Quadrotor
from sitl_mock.signing import SigningState
from sitl_mock.simulation import SimulationMixin
from sitl_mock.telemetry import TelemetryMixin

log = logging.getLogger("sitl_mock.autopilot")

PHYSICS_HZ = 250.0
__all__ = ["Autopilot", "FORCE_MAGIC", "PHYSICS_HZ", "load_dialect"]


def load_dialect(autopilot: str):
    """pymavlink dialect module: common for PX4, ardupilotmega for ArduPilot."""
    if autopilot == "ardupilot":
        from pymavlink.dialects.v20 import ardupilotmega as dialect
    else:
        from pymavlink.dialects.v20 import common as dialect
    return dialect


class Autopilot(SimulationMixin, CommanderMixin, MessageMixin, TelemetryMixin, ABC):
    """One multicopter; a flavour subclass supplies what differs between PX4 and ArduPilot."""

    flavour: ClassVar[str]
    mission_timing: ClassVar[ProtocolTiming]
    initial_mode: ClassVar[str]
    bytewise_params: ClassVar[bool]
    default_rates: ClassVar[dict[str, float]]

    def __init__(self, cfg: AutopilotConfig, transmit: Callable[[bytes], None],
                 conditions: LinkConditions | None = None,
                 setpoint_hook: Callable[[int, bool], None] | None = None) -> None:
        """Every piece of the vehicle's state, in one place (the mixins read it); long because
        it is the list of that state, grouped by concern."""
        self.cfg = cfg
        self.dialect = load_dialect(self.flavour)
        d = self.dialect
        self.mav = d.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self.mav.robust_parsing = True
        self.transmit = transmit
        self.conditions = conditions or LinkConditions()
        self.setpoint_hook = setpoint_hook
        self.dt = 1.0 / PHYSICS_HZ
        self.steps = 0
        self.sim_time = 0.0

        self.proj = MapProjection(*cfg.home)
        assert cfg.quad is not None
        self.quad = Quadrotor(cfg.quad, self.dt)
        self.wind = WindModel(cfg.seed * 1000 + cfg.sysid)
        self.faults = cfg.faults
        self.est_err = EstimatorError(cfg.seed * 1000 + cfg.sysid,
                                      wander=cfg.feature("wander"),
                                      landing_drift=cfg.feature("landing_drift"),
                                      velocity_bias=cfg.feature("velocity_bias"))
        self.est = EstimatedState()
        self.estimate_bad = cfg.bad_estimate
        #: m the autopilot moved its home altitude since boot (fault home_shift: PX4's
        #: in-flight home correction); the local origin stays where it was
        self.home_up = 0.0

        try:
            self.params = ParamTable(self.param_specs(cfg.sysid), self.bytewise_params,
                                     cfg.params)
        except ParamError as exc:
            raise ValueError(f"--param: {exc}") from None
        self.params.on_change(self._on_param_change)
        #: a parameter's value by name (the dict's own lookup: the step calls it many times)
        self.p: Callable[[str], float] = self.params.values.__getitem__

        # telemetry streams: name -> [interval_s (0 = off), next_due]
        rates = dict(self.default_rates)
        for name, hz in cfg.rates.items():
            if name not in rates:
                raise ValueError(f"{self.flavour} cannot stream {name}")
            if not (hz >= 0 and math.isfinite(hz)):
                raise ValueError(f"rate of {name} must be >= 0 Hz, not {hz}")
            rates[name] = hz
        self.rates = rates
        self.streams: dict[str, list[float]] = {
            n: [1.0 / hz if hz > 0 else 0.0, 0.0] for n, hz in rates.items()}
        self._msg_ids = {n: getattr(d, f"MAVLINK_MSG_ID_{n}") for n in self.streams}
        self._names_by_id = {v: k for k, v in self._msg_ids.items()}
        self._next_tel_due = 0.0

        # commander state
        self.armed = False
        self.mode = self.initial_mode
        self.ready = False
        self.crashed = False
        self.landed = True
        self.ever_armed_at: float | None = None
        self.armed_at = 0.0
        self.flew_since_arming = False
        self.landed_since = 0.0
        self.moved_at = -math.inf  # the last time the airframe moved (at rest from boot)
        # external accelerations: (until, accel, body frame?)
        self.shoves: list[tuple[float, tuple[float, float, float], bool]] = []
        self._near_ground_time = 0.0
        self.battery = max(0.0, min(1.0, cfg.battery_percent / 100.0))
        self.consumed_mah = 0.0
        self.current_a = 0.0
        self.failsafe: str | None = None

        # setpoints
        self.ext_sp: Setpoint | None = None  # last accepted external setpoint
        self.ext_sp_type_mask = 0
        self.sp_last = -math.inf
        self.sp_stream_start = -math.inf
        self.hold_point = (0.0, 0.0, 0.0, 0.0)  # x, y, z, yaw (of the estimate)
        self.takeoff_target_z = 0.0
        self.rtl_stage = "climb"
        self.active_sp: Setpoint | None = None
        self.setpoints_refused = 0

        # ground station
        self.gcs_last_heartbeat: float | None = None
        self._gcs_loss_done = False
        self.sent_counts: dict[int, int] = {}

        # geofence
        self.mission = MissionProtocol(self.mission_timing, self._mission_send,
                                       self._on_mission_change)
        self.fence = LocalFence()
        self.fence_breaches: set[str] = set()
        self.fence_breach_count = 0
        self.fence_breach_time = 0.0
        self._next_fence_check = 0.0

        # signing (the key persists in the vehicle's state file, as ArduPilot's storage)
        self.signing = SigningState.load(cfg.state_file, cfg.signing_key, rtc=cfg.rtc)
        self._apply_signing()
        self.refused: dict[str, int] = {}

        self._apply_params_all()

    # ================================================================== flavour interface
    @classmethod
    @abstractmethod
    def param_specs(cls, sysid: int) -> list[ParamSpec]:
        ...

    @abstractmethod
    def behaviour_setpoint(self, t: float) -> Setpoint | None:
        """The setpoint of the current mode (None: no position control)."""

    @abstractmethod
    def control(self, sp: Setpoint, s: EstimatedState) -> AttitudeCommand:
        ...

    @abstractmethod
    def reset_control(self) -> None:
        ...

    @abstractmethod
    def failsafes(self, t: float) -> None:
        ...

    @abstractmethod
    def request_mode(self, params: tuple, custom_mode: int | None) -> tuple[int, int]:
        """A mode request: DO_SET_MODE ``params`` or (when ``custom_mode`` is given) a SET_MODE
        message; returns (MAV_RESULT, the command id to acknowledge)."""

    @abstractmethod
    def arm_refusal(self) -> str | None:
        """Why arming is refused now (None: armable)."""

    @abstractmethod
    def cmd_takeoff(self, p: tuple, frame: int | None) -> tuple[int, Callable | None]:
        ...

    @abstractmethod
    def accept_setpoint_mode(self) -> bool:
        """Whether external setpoints are taken in the current mode."""

    @abstractmethod
    def fence_limits(self) -> tuple[bool, float | None, float | None]:
        """(fence on, max altitude above home or None, max horizontal distance or None)."""

    @abstractmethod
    def on_fence_breach(self, new: set[str]) -> None:
        ...

    @abstractmethod
    def wants_up(self, sp: Setpoint) -> bool:
        ...

    @abstractmethod
    def takeoff_pending(self) -> bool:
        ...

    def heartbeat_custom_mode(self) -> int:
        raise NotImplementedError

    def extra_commands(self) -> dict[int, Callable]:
        return {}

    def apply_params(self) -> None:
        """Push parameter values into the controllers (after any change)."""
        return None

    def on_landed_hook(self) -> None:
        return None

    def on_disarm_hook(self, reason: str) -> None:
        return None

    def estimator_flags(self) -> int:
        return 0

    @abstractmethod
    def sys_status_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) sensor bits (:mod:`sitl_mock.health`)."""

    @abstractmethod
    def prearm_ok(self) -> bool:
        """Whether the pre-arm checks pass now (MAV_SYS_STATUS_PREARM_CHECK healthy)."""

    # ================================================================== introspection
    def position_ned(self) -> tuple[float, float, float]:
        """True position (the airframe)."""
        s = self.quad.state
        return s.x, s.y, s.z

    def estimated_position_ned(self) -> tuple[float, float, float]:
        e = self.est
        return e.x, e.y, e.z


Autopilot._HANDLERS = {
    "HEARTBEAT": Autopilot._on_heartbeat,
    "COMMAND_LONG": Autopilot._on_command_long,
    "COMMAND_INT": Autopilot._on_command_int,
    "SET_MODE": Autopilot._on_set_mode,
    "TIMESYNC": Autopilot._on_timesync,
    "SETUP_SIGNING": Autopilot._on_setup_signing,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": Autopilot._on_set_position_target_global_int,
    "PARAM_REQUEST_READ": Autopilot._on_param_request_read,
    "PARAM_REQUEST_LIST": Autopilot._on_param_request_list,
    "PARAM_SET": Autopilot._on_param_set,
    "MISSION_COUNT": Autopilot._on_mission_count,
    "MISSION_ITEM_INT": Autopilot._on_mission_item_int,
    "MISSION_ITEM": Autopilot._on_mission_item,
    "MISSION_REQUEST_LIST": Autopilot._on_mission_request_list,
    "MISSION_REQUEST_INT": Autopilot._on_mission_request_int,
    "MISSION_REQUEST": Autopilot._on_mission_request,
    "MISSION_CLEAR_ALL": Autopilot._on_mission_clear_all,
    "MISSION_ACK": Autopilot._on_mission_ack,
}
