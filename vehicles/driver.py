"""The vehicle driver: one link, one autopilot flavour, one state tracker, per vehicle.

It connects (first heartbeat, system id), asks for telemetry at the rates the flight needs
(``SET_MESSAGE_INTERVAL``; the flavour adjusts the list: ArduPilot's estimator report is
EKF_STATUS_REPORT), for the local origin (``REQUEST_MESSAGE`` GPS_GLOBAL_ORIGIN and
HOME_POSITION) and for AUTOPILOT_VERSION (its capabilities choose the parameter encoding), and
wraps the flavour's commands, the parameter protocol (:mod:`vehicles.params`, the vehicle's
limits :mod:`vehicles.limits`, its link-loss failsafe :mod:`vehicles.failsafe`) and the fence
upload (:mod:`vehicles.fence`).

Setpoints go out as ``SET_POSITION_TARGET_LOCAL_NED`` in ``MAV_FRAME_LOCAL_NED``: position,
velocity, acceleration feed-forward, yaw and — with an 11th column — yaw rate (type mask 0:
nothing ignored; PX4 and ArduCopter both use the rate as feed-forward next to the yaw). A
10-column row leaves the yaw rate out (``YAW_RATE_IGNORE``). :meth:`VehicleDriver.encode_setpoint`
packs one into bytes (signed when the link signs) so the streamer only does a non-blocking
``sendto`` per vehicle and tick.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from vehicles.autopilots import Autopilot, Commander, CommandResult, autopilot_for
from vehicles.autopilots.base import message_name
from vehicles.failsafe import FailsafeChange, LinkLossFailsafe
from vehicles.fence import (
    CEILING_TOLERANCE,
    FenceError,
    FenceReport,
    FenceSpec,
    MissionClient,
    compare,
)
from vehicles.frames import GeodeticLike, LocalFrame
from vehicles.limits import VehicleLimits
from vehicles.link import LinkError, LinkEvent, LinkHub, MavLink, mavlink
from vehicles.params import ParamClient, ParamError, encoding_from_capabilities
from vehicles.signing import SigningConfig
from vehicles.state import StateTracker, VehicleState

log = logging.getLogger(__name__)

# ignore yaw rate only: position + velocity + acceleration feed-forward + yaw
TYPE_MASK_PVA_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# nothing ignored: position + velocity + acceleration feed-forward + yaw + yaw rate
TYPE_MASK_PVA_YAW_RATE = 0
#: rounds of telemetry requests at connect (each request sent up to 3 times without an ack)
TELEMETRY_REQUEST_ROUNDS = 3
#: tries of each parameter and mission-protocol step (a try costs its time-out only when the
#: answer is lost). QGroundControl re-sends a parameter read/write 5 times
#: (ParameterManager::_maxReadWriteRetry); on a radio link losing 20 % each way one exchange
#: fails 36 % of the time, so 6 tries lose one of 7 limit parameters in 1.5 % of the reads and
#: 10 tries in 0.03 %
PROTOCOL_RETRIES = 10
#: link-clock s a keyed link waits after the vehicle's first unsigned heartbeat for anything
#: that verifies, before it names the vehicle unsigned (two heartbeats at PX4's 1 Hz)
UNSIGNED_GRACE = 2.0
MSG = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (
    "HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS",
    "BATTERY_STATUS", "EXTENDED_SYS_STATE", "ESTIMATOR_STATUS", "GPS_GLOBAL_ORIGIN",
    "HOME_POSITION", "POSITION_TARGET_LOCAL_NED", "GPS_RAW_INT", "VFR_HUD",
    "AUTOPILOT_VERSION")}


def telemetry_rates(ts: float) -> dict[int, float]:
    """Message rates (Hz, vehicle time; 0 = off) for a flight at setpoint period ``ts``:
    position, heading and heartbeat (mode changes are noticed within one period) at 1/Ts, the
    rest slower, and what the flight does not use off (30 vehicles share one ground station).
    The heading is judged at every position sample: at half the rate a sample held up to 2·Ts
    reads, in a 60°/s turn, 6° behind what the vehicle flies (measured on PX4 SIH). The GNSS
    fix at 5 Hz: the analysis checks the estimator's velocity against the receiver's."""
    fast = 1.0 / ts
    return {MSG["HEARTBEAT"]: fast, MSG["LOCAL_POSITION_NED"]: fast, MSG["ATTITUDE"]: fast,
            MSG["EXTENDED_SYS_STATE"]: 5.0, MSG["GLOBAL_POSITION_INT"]: 5.0,
            MSG["SYS_STATUS"]: 2.0, MSG["BATTERY_STATUS"]: 1.0, MSG["HOME_POSITION"]: 0.5,
            MSG["ESTIMATOR_STATUS"]: 2.0, MSG["POSITION_TARGET_LOCAL_NED"]: 2.0,
            MSG["GPS_RAW_INT"]: 5.0, MSG["VFR_HUD"]: 0.0}


class VehicleDriver:
    """A vehicle seen from the ground station."""

    def __init__(self, vehicle_id: str, url: str, autopilot: str | Autopilot,
                 mission_origin: Any, *, sysid: int | None = None, clock: Any = None,
                 on_message: Callable[[str, Any, float], None] | None = None,
                 on_command: Callable[[str, CommandResult], None] | None = None,
                 on_change: Callable[[str, VehicleState, VehicleState], None] | None = None,
                 hub: LinkHub | None = None, signing: SigningConfig | None = None,
                 on_link_event: Callable[[str, LinkEvent], None] | None = None,
                 link_options: dict[str, Any] | None = None) -> None:
        """``signing``: sign this vehicle's link (None: unsigned, pinned by address);
        ``on_link_event(vehicle_id, event)``: spoofing / signing / pinning events, once per
        source (receiver thread, must be quick); ``link_options``: extra
        :class:`~vehicles.link.MavLink` keywords (``min_loss_timeout``, ``repin_after``...)."""
        self.vehicle_id = vehicle_id
        self.autopilot = autopilot_for(autopilot) if isinstance(autopilot, str) else autopilot
        self.link = MavLink(url, sysid=sysid, dialect=self.autopilot.dialect, clock=clock,
                            name=vehicle_id, hub=hub, signing=signing,
                            **(link_options or {}))
        if on_link_event is not None:
            self.link.add_event_listener(lambda ev: on_link_event(vehicle_id, ev))
        self._params: ParamClient | None = None
        self.clock = self.link.clock
        self.tracker = StateTracker(
            vehicle_id, mission_origin, self.autopilot.decode_mode,
            on_change=(lambda old, new: on_change(vehicle_id, old, new)) if on_change else None)
        # the tracker listens first, so a heartbeat is already in the state when the
        # commander (which confirms commands whose ack was lost from the state) sees it
        self.link.add_listener(self.tracker)
        self.commander = Commander(
            self.link, vehicle_id,
            on_result=(lambda r: on_command(vehicle_id, r)) if on_command else None,
            state=self.tracker.snapshot)
        if on_message is not None:
            self.link.add_listener(lambda msg, t: on_message(vehicle_id, msg, t))
        self._boot = time.monotonic()

    # ---- connection ----------------------------------------------------------------------
    def open(self) -> None:
        self.link.open()

    def connect(self, timeout: float, ts: float = 0.05) -> None:
        """Wait for the heartbeat, request telemetry and the origin (link-clock seconds).

        Raises :class:`LinkError` when no heartbeat comes (naming a signing problem when that
        is why). A vehicle that signs while this link has no key is connected without
        requests (it would drop them): :meth:`signing_problem` names it."""
        if self.link.mav is None:
            self.open()
        if not self._wait_heartbeat(timeout):
            problem = self.link.signing_problem()
            if problem:
                raise LinkError(problem)
            raise LinkError(f"{self.vehicle_id}: no heartbeat on {self.link.url} within "
                            f"{timeout:.0f} s")
        problem = self.link.signing_problem()
        if problem:
            # the vehicle signs and this link has no key (or the key is wrong): it drops every
            # request; say so instead of asking in vain (preflight refuses the vehicle)
            log.warning("%s", problem)
            return
        rates = self.autopilot.telemetry_rates(telemetry_rates(ts))
        unanswered: list[int] = []
        refused = self.autopilot.request_telemetry(self.commander, rates, unanswered)
        # a lossy link: a request without any ack is asked again (an ack, accepting or not,
        # proves it arrived); ArduPilot streams nothing it was not asked for
        for _ in range(TELEMETRY_REQUEST_ROUNDS - 1):
            if not unanswered:
                break
            again: list[int] = []
            refused += self.autopilot.request_telemetry(
                self.commander, {i: rates[i] for i in unanswered}, again)
            unanswered = again
        for text in refused:
            log.info("%s: telemetry request refused: %s", self.vehicle_id, text)
        for msg_id in unanswered:
            log.warning("%s: no answer to the telemetry request for %s", self.vehicle_id,
                        message_name(self.link.dialect, msg_id))
        self.autopilot.request_message(self.commander, MSG["AUTOPILOT_VERSION"])
        self.request_origin()

    def _wait_heartbeat(self, timeout: float, grace: float = UNSIGNED_GRACE) -> bool:
        """:meth:`MavLink.wait_heartbeat`, ending early (False) when a link meant to be signed
        dropped an unsigned vehicle heartbeat ``grace`` s ago (link clock) and nothing from
        the vehicle has verified since: it does not sign, and waiting out ``timeout`` would
        not change that. The grace (two heartbeats at PX4's 1 Hz) keeps a spoofer's unsigned
        heartbeats from cutting short the connection to a vehicle that does sign."""
        link = self.link
        if link.signing is None:
            return link.wait_heartbeat(timeout)
        deadline = link.clock.now() + timeout
        first_unsigned: float | None = None
        while True:
            now = link.clock.now()
            if now >= deadline:
                return link.connected
            if link.wait_heartbeat(min(deadline - now, 0.05)):
                return True
            seen = link.observed_signing()
            if seen.unsigned_heartbeats and first_unsigned is None:
                first_unsigned = link.clock.now()
            if first_unsigned is not None and not seen.verified and \
                    link.clock.now() - first_unsigned >= grace:
                return False

    def signing_problem(self) -> str | None:
        """One line when this vehicle is meant to be signed but answers unsigned or with
        another key, or signs while this link has no key (its commands are dropped): refuse
        to fly it. None when signing works, or is used on neither side."""
        return self.link.signing_problem()

    @property
    def signed(self) -> bool:
        """The link signs, and the vehicle's messages verify with its key."""
        seen = self.link.observed_signing()
        return seen.configured and seen.verified > 0

    def request_origin(self) -> None:
        for name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
            self.autopilot.request_message(self.commander, MSG[name])

    def wait_origin(self, timeout: float) -> bool:
        """Wait until the local origin is known (re-requesting it every second)."""
        deadline = self.clock.now() + timeout
        next_request = self.clock.now() + 1.0
        while self.clock.now() < deadline:
            if self.tracker.frame is not None:
                return True
            if self.clock.now() >= next_request:
                self.request_origin()
                next_request = self.clock.now() + 1.0
            time.sleep(0.02 / self.clock.speedup)
        return self.tracker.frame is not None

    def close(self) -> None:
        self.link.close()

    # ---- state ---------------------------------------------------------------------------
    def state(self) -> VehicleState:
        self.tracker.set_link(self.link.health())
        return self.tracker.snapshot()

    @property
    def frame(self) -> LocalFrame | None:
        return self.tracker.frame

    # ---- setpoints -----------------------------------------------------------------------
    def encode_setpoint(self, time_boot_ms: int, ned: np.ndarray | Any) -> bytes:
        """Pack one setpoint (local NED, see :meth:`LocalFrame.rows_to_vehicle`):
        ``[x, y, z, vx, vy, vz, ax, ay, az, yaw]`` (yaw rate not sent) or the same with
        ``yaw_rate`` (rad/s, NED: clockwise positive) as an 11th value (a NaN rate is not
        sent)."""
        values = [float(x) for x in ned]
        if len(values) == 11 and values[10] == values[10]:
            mask, rate = TYPE_MASK_PVA_YAW_RATE, values[10]
        elif len(values) in (10, 11):
            mask, rate = TYPE_MASK_PVA_YAW, 0.0
        else:
            raise ValueError(f"a setpoint row has 10 or 11 values, not {len(values)}")
        link = self.link
        msg = link.mav.set_position_target_local_ned_encode(
            time_boot_ms & 0xFFFFFFFF, link.target_system or 1, link.target_component,
            mavlink.MAV_FRAME_LOCAL_NED, mask, *values[:10], rate)
        return link.pack(msg)

    def send_bytes(self, buf: bytes) -> bool:
        return self.link.send_bytes(buf)

    # ---- parameters, limits, fence --------------------------------------------------------
    def param_encoding(self, timeout: float = 1.0) -> str:
        """The parameter encoding AUTOPILOT_VERSION announces (the flavour's when it does not
        come within ``timeout``)."""
        deadline = self.clock.now() + timeout
        while self.tracker.snapshot().capabilities is None and self.clock.now() < deadline:
            time.sleep(0.02 / self.clock.speedup)
        caps = self.tracker.snapshot().capabilities
        if caps is None:
            log.info("%s: no AUTOPILOT_VERSION; assuming %s parameter encoding",
                     self.vehicle_id, self.autopilot.param_encoding)
        return encoding_from_capabilities(caps, self.autopilot.param_encoding)

    @property
    def params(self) -> ParamClient:
        """The parameter client (created on first use, encoding from AUTOPILOT_VERSION)."""
        if self._params is None:
            self._params = ParamClient(self.link, self.vehicle_id, self.param_encoding())
        return self._params

    def read_params(self, names: Any, *, timeout: float = 1.0,
                    retries: int = PROTOCOL_RETRIES) -> dict[str, float | int]:
        """``PARAM_REQUEST_READ`` each name; raises :class:`~vehicles.params.ParamError`."""
        return self.params.read(names, timeout=timeout, retries=retries)

    def set_param(self, name: str, value: float, *, timeout: float = 1.0,
                  retries: int = PROTOCOL_RETRIES) -> float | int:
        """``PARAM_SET`` confirmed by ``PARAM_VALUE``; raises ParamError."""
        return self.params.set(name, value, timeout=timeout, retries=retries)

    def read_system_id(self, *, timeout: float = 1.0,
                       retries: int = PROTOCOL_RETRIES) -> tuple[str, int]:
        """(parameter, value) of the vehicle's own system id: the first of the flavour's
        :attr:`~vehicles.autopilots.base.Autopilot.sysid_parameters` it reports (ArduPilot
        master ``MAV_SYSID``, older ``SYSID_THISMAV``; PX4 ``MAV_SYS_ID``). All names are
        asked at once, ``retries`` times; ParamError when none answers."""
        names = self.autopilot.sysid_parameters
        if not names:
            raise ParamError(f"{self.vehicle_id}: {self.autopilot.name} has no system-id "
                             f"parameter")
        for _ in range(max(1, retries)):
            got = self.params.read_available(names, timeout=timeout, retries=1)
            for name in names:
                if name in got:
                    return name, int(got[name])
        raise ParamError(f"{self.vehicle_id}: no PARAM_VALUE for {' or '.join(names)} after "
                         f"{max(1, retries)} requests")

    def set_system_id(self, sysid: int, *, timeout: float = 1.0,
                      retries: int = PROTOCOL_RETRIES) -> str:
        """Set the vehicle's own system id in the parameter it has (:meth:`read_system_id`),
        confirmed by ``PARAM_VALUE``; returns that parameter's name. The autopilots use the
        new id from their next boot. ValueError for an id outside the flavour's range."""
        lo, hi = self.autopilot.sysid_range
        if not (isinstance(sysid, int) and lo <= sysid <= hi):
            raise ValueError(f"{self.vehicle_id}: system id {sysid!r} is outside "
                             f"{self.autopilot.name}'s {lo}..{hi}")
        name, current = self.read_system_id(timeout=timeout, retries=retries)
        if current != sysid:
            self.set_param(name, sysid, timeout=timeout, retries=retries)
        return name

    def read_limits(self, *, timeout: float = 1.0,
                    retries: int = PROTOCOL_RETRIES) -> VehicleLimits:
        """The vehicle's own limits (:class:`~vehicles.limits.VehicleLimits`), read from its
        parameters (the optional ones once: a firmware without them leaves them unknown);
        raises ParamError naming a parameter that is missing or not positive."""
        ap = self.autopilot
        values = dict(self.read_params(ap.limit_parameters, timeout=timeout, retries=retries))
        if ap.optional_limit_parameters:
            values.update(self.params.read_available(ap.optional_limit_parameters,
                                                     timeout=timeout, retries=1))
        try:
            return ap.limits_from_parameters({k: float(v) for k, v in values.items()})
        except ValueError as exc:
            raise ParamError(f"{self.vehicle_id}: {exc}") from None

    def workspace_fence(self, mission_origin: GeodeticLike, ws_min: Any, ws_max: Any
                        ) -> FenceSpec:
        """K3 fence for this vehicle: the workspace box, its top measured above this
        vehicle's home (HOME_POSITION; its local origin when no home came)."""
        s = self.state()
        home = s.home or s.origin
        if home is None:
            raise FenceError(f"{self.vehicle_id}: no home position: cannot place the fence "
                             f"ceiling")
        try:
            return FenceSpec.from_workspace(mission_origin, ws_min, ws_max, home)
        except FenceError as exc:
            raise FenceError(f"{self.vehicle_id}: {exc}") from None

    def upload_fence(self, fence: FenceSpec, *, action: str = "hold", timeout: float = 1.5,
                     retries: int = PROTOCOL_RETRIES) -> FenceReport:
        """Upload ``fence`` (mission protocol, MAV_MISSION_TYPE_FENCE), read it back and
        compare, then set and verify the flavour's fence parameters (ceiling, breach
        ``action``: hold, land, rtl or report). Raises FenceError / ParamError, one line."""
        try:
            wanted = self.autopilot.fence_parameters(fence.max_altitude, action)
        except ValueError as exc:
            raise FenceError(f"{self.vehicle_id}: {exc}") from None
        items = fence.items()
        client = MissionClient(self.link, self.vehicle_id, timeout=timeout, retries=retries)
        acknowledged = client.upload(items)
        compare(items, client.download(), self.vehicle_id)  # the read-back decides
        if not acknowledged:
            log.info("%s: fence upload confirmed by its read-back (the MISSION_ACK was lost)",
                     self.vehicle_id)
        for name, value in wanted.items():
            self.set_param(name, value, timeout=timeout, retries=retries)
        # read back what the vehicle holds now (a later PARAM_SET may have reset an earlier)
        held = self.read_params(list(wanted), timeout=timeout, retries=retries)
        for name, value in wanted.items():
            if abs(float(held[name]) - value) > 1e-3 * max(1.0, abs(value)):
                raise FenceError(f"{self.vehicle_id}: {name} reads {held[name]:g} after "
                                 f"setting {value:g}")
        return FenceReport(len(items), fence.max_altitude,
                           {k: float(v) for k, v in held.items()}, action, fence.top_amsl)

    def keep_ceiling(self, top_amsl: float, current: float, *, timeout: float = 1.0,
                     retries: int = 2) -> tuple[float, float] | None:
        """Hold the fence ceiling at ``top_amsl`` (m AMSL) while the vehicle's home moves
        (:meth:`FenceSpec.ceiling_above`): when the ceiling parameter, ``current`` m above
        home, is more than :data:`~vehicles.fence.CEILING_TOLERANCE` from what the home it
        reports now needs, it is set again. (new value, home altitude) when it was set; None
        when nothing was to do. Raises ParamError."""
        s = self.state()
        name = self.autopilot.ceiling_parameter
        if s.home is None or not name or not math.isfinite(top_amsl):
            return None
        wanted = FenceSpec.ceiling_above(top_amsl, s.home.alt)
        if abs(wanted - current) <= CEILING_TOLERANCE:
            return None
        self.set_param(name, wanted, timeout=timeout, retries=retries)
        return wanted, s.home.alt

    # ---- link-loss failsafe (vehicles.failsafe) -------------------------------------------
    def read_link_failsafe(self, *, timeout: float = 1.0,
                           retries: int = PROTOCOL_RETRIES) -> LinkLossFailsafe:
        """What the autopilot does by itself when the ground station falls silent (PX4
        NAV_DLL_ACT / COM_DL_LOSS_T, COM_OBL_RC_ACT / COM_OF_LOSS_T; ArduPilot FS_GCS_ENABLE /
        FS_GCS_TIMEOUT, FS_OPTIONS, GUID_TIMEOUT), read now; raises ParamError."""
        values = self.read_params(self.autopilot.failsafe_parameters, timeout=timeout,
                                  retries=retries)
        return self.autopilot.failsafe_from_parameters({k: float(v) for k, v in values.items()})

    def set_link_failsafe(self, action: str = "land", *, gcs_timeout: float | None = None,
                          timeout: float = 1.0,
                          retries: int = PROTOCOL_RETRIES) -> FailsafeChange:
        """Make the autopilot ``action`` ("hold", "rtl" or "land") on its own when the ground
        station is lost — after ``gcs_timeout`` s without its heartbeat (None: the vehicle's
        setting), and on PX4 also when the setpoints stop (COM_OBL_RC_ACT). Each parameter is
        set and confirmed, then the whole failsafe read back. Returns the previous values (for
        :meth:`restore_parameters` after the flight) and the new failsafe. Raises ParamError
        (one line naming the vehicle) for a refused value or an action the flavour lacks."""
        before = self.read_params(self.autopilot.failsafe_parameters, timeout=timeout,
                                  retries=retries)
        current = {k: float(v) for k, v in before.items()}
        try:
            wanted = self.autopilot.failsafe_settings(action, gcs_timeout, current)
        except ValueError as exc:
            raise ParamError(f"{self.vehicle_id}: {exc}") from None
        previous = {name: current[name] for name in wanted}
        for name, value in wanted.items():
            if current[name] != value:
                self.set_param(name, value, timeout=timeout, retries=retries)
        now = self.read_link_failsafe(timeout=timeout, retries=retries)
        for name, value in wanted.items():
            if now.parameters[name] != value:
                raise ParamError(f"{self.vehicle_id}: {name} reads {now.parameters[name]:g} "
                                 f"after setting {value:g}")
        return FailsafeChange(previous, now)

    def restore_parameters(self, values: dict[str, float], *, timeout: float = 1.0,
                           retries: int = PROTOCOL_RETRIES) -> None:
        """Set each parameter back (e.g. :attr:`FailsafeChange.previous` after the flight),
        each confirmed; raises ParamError naming the first that could not be set."""
        for name, value in values.items():
            self.set_param(name, value, timeout=timeout, retries=retries)

    # ---- commands (raise CommandError on refusal) ----------------------------------------
    def set_mode(self, mode: str) -> CommandResult:
        return self.autopilot.set_mode(self.commander, mode)

    def arm(self) -> CommandResult:
        return self.autopilot.arm(self.commander)

    def disarm(self, force: bool = False) -> CommandResult:
        return self.autopilot.disarm(self.commander, force)

    def hold(self) -> CommandResult:
        return self.autopilot.hold(self.commander)

    def land(self) -> CommandResult:
        return self.autopilot.land(self.commander)

    def rtl(self) -> CommandResult:
        return self.autopilot.rtl(self.commander)

    def takeoff(self, altitude_above_home: float) -> None:
        s = self.state()
        amsl = s.home.alt if s.home is not None else (s.origin.alt if s.origin else 0.0)
        self.autopilot.takeoff(self.commander, altitude_above_home, amsl)

    def enter_offboard(self, stream_age: Callable[[], float]) -> CommandResult:
        return self.autopilot.enter_offboard(
            self.commander, stream_age, lambda s: time.sleep(s / self.clock.speedup))
