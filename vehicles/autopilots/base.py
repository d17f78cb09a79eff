"""What every autopilot flavour shares: the command protocol and the flavour interface.

Command protocol (MAVLink "command protocol"): a ``COMMAND_LONG`` is sent and its
``COMMAND_ACK`` awaited for ``timeout`` s; without an ack it is re-sent with ``confirmation``
incremented, up to ``retries`` times. ``MAV_RESULT_IN_PROGRESS`` extends the wait. Anything but
``ACCEPTED`` raises :class:`CommandError` whose message names the command, the ``MAV_RESULT``
and the autopilot's ``STATUSTEXT`` sent meanwhile (e.g. "Arming denied: battery low").

Flavours (:mod:`.px4`, :mod:`.ardupilot`) encode modes and implement the entry into offboard
control, arming, takeoff, land, RTL, hold and telemetry requests (``SET_MESSAGE_INTERVAL``).
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from vehicles.failsafe import LinkLossFailsafe
from vehicles.limits import VehicleLimits
from vehicles.link import MavLink, dialect_module, mavlink
from vehicles.state import prearm_verdict_pending

log = logging.getLogger(__name__)

MAV_RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
FORCE_DISARM_MAGIC = 21196
OFFBOARD_MARGIN = 0.2  # s of stream beyond the autopilot's minimum, for the one in flight
#: sends of a mode change, arming or disarming without an ack before giving up: with 20 %
#: loss each way one exchange fails 36 % of the time, three in a row 4.7 %; the vehicle's own
#: state confirms a command whose ack was lost, so what fails is every uplink lost: five in a
#: row 0.03 % (a mission's two dozen commands: 0.8 %), eight 3·10⁻⁶
STATE_CONFIRMED_RETRIES = 8
#: link-clock seconds a mode change or disarm waits for its ack before it is sent again: eight
#: sends in ~5.6 s, about the five-second budget of five 1-s sends (an ack that comes after the
#: next send still counts: a link with more latency than this only sends more copies)
STATE_CONFIRMED_TIMEOUT = 0.7
_CONFIRMED = -1  # _wait_ack: the vehicle's state showed the effect before any ack
_MODE_TEXT = re.compile(r"^(?:Mode|Flight mode)\s*(?:change)?\s*:\s*([A-Za-z_.]+)", re.I)


def message_name(dialect: str, msg_id: int) -> str:
    known = dialect_module(dialect).mavlink_map
    return known[msg_id].msgname if msg_id in known else str(msg_id)


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def result_name(result: int | None) -> str:
    if result is None:
        return "no COMMAND_ACK"
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


@dataclass
class CommandResult:
    """The outcome of one command: ``result`` None means no ack came."""

    command: int
    params: tuple[float, ...]
    result: int | None
    attempts: int
    elapsed: float  # link-clock seconds
    statustext: list[str] = field(default_factory=list)
    #: "ack": the COMMAND_ACK said so; "state": no ack came (or a re-sent command was refused
    #: because the first one had already worked) but the vehicle's own state — its heartbeat's
    #: mode and armed flag, its landed state — shows the command took effect
    confirmed_by: str = "ack"
    #: why no ack may have come (the link's signing problem), for the error message
    note: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == MAV_RESULT_ACCEPTED

    def describe(self) -> str:
        text = f"{command_name(self.command)}: {result_name(self.result)}"
        if self.result is None:
            text += f" after {self.attempts} attempts"
        elif self.confirmed_by == "state":
            text += " (confirmed by the vehicle's state; the ack was lost)"
        if self.statustext:
            text += " — " + "; ".join(dict.fromkeys(self.statustext))
        if self.note:
            text += f" — {self.note}"
        return text

    def as_dict(self) -> dict[str, Any]:
        return {"command": command_name(self.command), "command_id": self.command,
                "params": list(self.params), "result": result_name(self.result),
                "result_id": self.result, "attempts": self.attempts, "elapsed": self.elapsed,
                "statustext": list(self.statustext), "confirmed_by": self.confirmed_by,
                "note": self.note}


class CommandError(RuntimeError):
    """The autopilot refused a command or did not answer; ``str()`` says so in words."""

    def __init__(self, vehicle: str, result: CommandResult, what: str = "") -> None:
        self.vehicle = vehicle
        self.result = result
        prefix = f"{vehicle}: {what} refused" if what else f"{vehicle}: command refused"
        super().__init__(f"{prefix} ({result.describe()})")


class Commander:
    """Sends commands to one vehicle and waits for their acks (thread-safe).

    ``on_result(result)`` is called after every command (for the flight log).
    """

    def __init__(self, link: MavLink, name: str = "",
                 on_result: Callable[[CommandResult], None] | None = None,
                 state: Callable[[], Any] | None = None) -> None:
        """``state()``: the vehicle's current :class:`~vehicles.state.VehicleState` (the
        driver's tracker), used to confirm commands whose ack was lost."""
        self.link = link
        self.name = name or link.name
        self.on_result = on_result
        self.state = state
        self._cond = threading.Condition()
        self._acks: deque[Any] = deque(maxlen=64)
        self._texts: deque[tuple[float, int, str]] = deque(maxlen=64)
        self._lock = threading.Lock()  # one command at a time per vehicle
        link.add_listener(self._on_message)

    def _on_message(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            # ours only: the vehicle addresses the ack to the sender (a GCS whose commands
            # GcsForwarder passes on gets its acks through our link too)
            sysid, compid = self.link.source
            if getattr(msg, "target_system", 0) not in (0, sysid) or \
                    getattr(msg, "target_component", 0) not in (0, compid):
                return
            with self._cond:
                self._acks.append(msg)
                self._cond.notify_all()
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            with self._cond:
                self._texts.append((time.monotonic(), msg.severity, text.rstrip("\x00")))

    def statustext_since(self, since: float, max_severity: int = 5) -> list[str]:
        """STATUSTEXTs (severity ≤ NOTICE by default) received since ``since`` (monotonic)."""
        with self._cond:
            return [t for (at, sev, t) in self._texts if at >= since and sev <= max_severity]

    def command_long(self, command: int, params: Sequence[float] = (), *,
                     timeout: float = 1.0, retries: int = 3,
                     in_progress_timeout: float = 10.0,
                     confirm: Callable[[], bool] | None = None) -> CommandResult:
        """Send ``command`` with up to 7 ``params``; wait for its ack (link-clock seconds).

        Without an ack within ``timeout`` the command is sent again (``confirmation`` + 1), up
        to ``retries`` times. ``confirm()`` — "the vehicle's state shows the command took
        effect", e.g. its heartbeat reports the new mode — ends the wait as an acceptance when
        the ack is lost, and turns the refusal of a re-sent command into one when the first
        send had in fact worked (QGroundControl validates mode changes against the heartbeat
        the same way: FirmwarePlugin::_setFlightModeAndValidate). A last ``timeout`` is given
        to ``confirm`` after the final attempt.
        """
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        link = self.link
        speed = link.clock.speedup
        with self._lock:
            t_start = time.monotonic()
            started = link.clock.now()
            result: int | None = None
            attempts = 0
            by = "ack"
            with self._cond:
                self._acks.clear()
            for confirmation in range(max(1, retries)):
                attempts += 1
                if link.target_system is None:
                    break
                link.send(link.mav.command_long_encode(
                    link.target_system, link.target_component, command, confirmation, *p))
                result = self._wait_ack(command, timeout / speed, in_progress_timeout / speed,
                                        confirm)
                if result == _CONFIRMED:
                    result, by = MAV_RESULT_ACCEPTED, "state"
                    break
                if result is not None:
                    break
                log.info("%s: no ack for %s (attempt %d)", self.name, command_name(command),
                         attempts)
                if link.signing_problem():
                    break  # the vehicle drops our frames (its key, not loss): say so now
            if confirm is not None and result != MAV_RESULT_ACCEPTED and \
                    (result is None or attempts > 1) and \
                    self._wait_confirmed(confirm, timeout / speed):
                log.info("%s: %s confirmed by the vehicle's state (%s)", self.name,
                         command_name(command),
                         "no ack" if result is None else f"re-sent: {result_name(result)}")
                result, by = MAV_RESULT_ACCEPTED, "state"
            if result is not None and result != MAV_RESULT_ACCEPTED:
                # PX4 often sends its reason just after the ack
                end = time.monotonic() + 0.3 / speed
                while time.monotonic() < end and not self.statustext_since(t_start):
                    time.sleep(0.01)
            texts = self.statustext_since(t_start) if result != MAV_RESULT_ACCEPTED else []
            note = (link.signing_problem() or "") if result is None else ""
            out = CommandResult(command, p, result, attempts, link.clock.now() - started, texts,
                                by, note)
        if self.on_result is not None:
            self.on_result(out)
        return out

    def _wait_ack(self, command: int, timeout: float, in_progress_timeout: float,
                  confirm: Callable[[], bool] | None = None) -> int | None:
        """The ack's result, :data:`_CONFIRMED` when ``confirm()`` came true first, None on
        time-out (wall seconds)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                while self._acks:
                    ack = self._acks.popleft()
                    if ack.command != command:
                        continue
                    if ack.result == MAV_RESULT_IN_PROGRESS:
                        deadline = time.monotonic() + in_progress_timeout
                        continue
                    return int(ack.result)
                if confirm is not None and confirm():
                    return _CONFIRMED
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining if confirm is None else min(remaining, 0.02))

    @staticmethod
    def _wait_confirmed(confirm: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            if confirm():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)

    def confirm_state(self, check: Callable[[Any], bool],
                      stamp: str = "heartbeat_time") -> Callable[[], bool] | None:
        """A ``confirm`` for :meth:`command_long`: ``check(state)`` on a state whose
        ``stamp`` (link-clock time of the message it comes from) is not older than now, i.e.
        on news from the vehicle after the command was sent. None without a state source."""
        source = self.state
        if source is None:
            return None
        since = self.link.clock.now()

        def confirmed() -> bool:
            st = source()
            t = getattr(st, stamp, math.nan)
            return bool(t >= since and check(st))  # nan >= since is False

        return confirmed

    def require(self, command: int, params: Sequence[float] = (), what: str = "",
                **kwargs: Any) -> CommandResult:
        """:meth:`command_long`, raising :class:`CommandError` unless accepted."""
        result = self.command_long(command, params, **kwargs)
        if not result.accepted:
            raise CommandError(self.name, result, what or command_name(command))
        return result


class Autopilot(ABC):
    """One autopilot flavour's quirks. Stateless: every method takes the vehicle's commander.

    ``stream_before_offboard``: seconds of setpoint stream the autopilot needs before it accepts
    offboard control (PX4: > 0.5 s, we use 1 s). ``takeoff_by_setpoints``: a landed vehicle
    climbs by following setpoints once armed in offboard (PX4) or needs ``NAV_TAKEOFF`` (ArduPilot).
    """

    name: ClassVar[str]
    dialect: ClassVar[str]
    offboard_mode: ClassVar[str]
    hold_mode: ClassVar[str]
    land_mode: ClassVar[str]
    rtl_mode: ClassVar[str]
    stream_before_offboard: ClassVar[float] = 0.0
    takeoff_by_setpoints: ClassVar[bool] = False
    #: parameter value encoding when AUTOPILOT_VERSION does not say (see vehicles.params)
    param_encoding: ClassVar[str] = "bytewise"
    #: limits field -> (parameter, factor to SI); :meth:`limits_from_parameters` needs them all
    limit_sources: ClassVar[dict[str, tuple[str, float]]] = {}
    #: limits fields whose parameter may be missing on some versions (then unknown)
    optional_limit_sources: ClassVar[dict[str, tuple[str, float]]] = {}
    #: fields whose parameter value 0 means "no limit" (ArduCopter ATC_RATE_Y_MAX 0)
    zero_is_unlimited: ClassVar[frozenset[str]] = frozenset()
    #: the parameter holding the vehicle's own MAVLink system id, newest name first (the first
    #: one the vehicle reports is used), and the ids it takes
    sysid_parameters: ClassVar[tuple[str, ...]] = ()
    sysid_range: ClassVar[tuple[int, int]] = (1, 254)
    #: fence breach action name -> the flavour's parameter value (see :meth:`fence_parameters`)
    fence_actions: ClassVar[dict[str, int]] = {}

    @abstractmethod
    def decode_mode(self, base_mode: int, custom_mode: int) -> tuple[str, bool]:
        """(mode name, is the offboard/guided mode) from a HEARTBEAT."""

    @abstractmethod
    def mode_params(self, mode: str) -> tuple[float, ...]:
        """``MAV_CMD_DO_SET_MODE`` params for ``mode`` (raises KeyError on an unknown name)."""

    @abstractmethod
    def takeoff(self, cmd: Commander, altitude_above_home: float, home_amsl: float) -> None:
        """Command a takeoff to ``altitude_above_home`` metres."""

    @property
    def limit_parameters(self) -> tuple[str, ...]:
        """The parameters every limit needs (read at preflight; one missing refuses)."""
        return tuple(dict.fromkeys(p for p, _ in self.limit_sources.values()))

    @property
    def optional_limit_parameters(self) -> tuple[str, ...]:
        """Parameters read when present (an older firmware may not have them)."""
        return tuple(dict.fromkeys(p for p, _ in self.optional_limit_sources.values()))

    def limits_from_parameters(self, params: dict[str, float]) -> VehicleLimits:
        """The vehicle's limits in SI: each field's parameter times its factor
        (:attr:`limit_sources`, then :attr:`optional_limit_sources` where reported); a field in
        :attr:`zero_is_unlimited` whose parameter is 0 is None (no limit). KeyError names a
        required parameter missing from ``params``; ValueError one that is not positive."""
        values: dict[str, float | None] = {}
        sources: dict[str, str] = {}
        raw: dict[str, float] = {}
        table = {**self.limit_sources, **{f: s for f, s in self.optional_limit_sources.items()
                                          if s[0] in params}}
        for fname, (pname, factor) in table.items():
            value = float(params[pname])
            raw[pname] = value
            sources[fname] = pname
            values[fname] = None if (value == 0 and fname in self.zero_is_unlimited) \
                else value * factor
        return VehicleLimits(**values, autopilot=self.name, parameters=raw,  # type: ignore[arg-type]
                             sources=sources)

    #: the parameter of :meth:`fence_parameters` that holds the ceiling (m above home)
    ceiling_parameter: ClassVar[str] = ""

    @abstractmethod
    def fence_parameters(self, max_altitude: float, action: str) -> dict[str, float]:
        """Parameters (in the order to set them) that enable the uploaded inclusion polygon
        and an altitude ceiling ``max_altitude`` m above home, with breach ``action``."""

    #: the parameters of the link-loss failsafe (:mod:`vehicles.failsafe`), in reading order
    failsafe_parameters: ClassVar[tuple[str, ...]] = ()

    def failsafe_from_parameters(self, params: dict[str, float]) -> LinkLossFailsafe:
        """The link-loss failsafe the values of :attr:`failsafe_parameters` describe."""
        raise NotImplementedError(f"{self.name}: no link-loss failsafe model")

    def failsafe_settings(self, action: str, gcs_timeout: float | None,
                          current: dict[str, float]) -> dict[str, float]:
        """The parameter values (in the order to set them) for the GCS-loss failsafe
        ``action`` (one of :data:`vehicles.failsafe.LINK_LOSS_ACTIONS`) after ``gcs_timeout``
        s (None: keep the vehicle's), given the ``current`` values; ValueError for an action
        or time-out the autopilot cannot take."""
        raise NotImplementedError(f"{self.name}: no link-loss failsafe model")

    def telemetry_rates(self, rates_hz: dict[int, float]) -> dict[int, float]:
        """The flavour's version of the generic telemetry request (message id -> Hz)."""
        return dict(rates_hz)

    # ---- arming readiness (the preflight) --------------------------------------------------
    def preflight_problems(self, vehicle_id: str, state: Any) -> list[str]:
        """What the vehicle's own reports say against arming, one line each: the estimator
        (its report decoded with the flavour's semantics, :class:`vehicles.state.EstimatorStatus`)
        and the autopilot's pre-arm verdict (:meth:`prearm_problem`)."""
        out = []
        est = state.estimator
        if est is not None and not est.ok:
            out.append(f"{vehicle_id}: estimator not healthy ({est.describe()})")
        problem = self.prearm_problem(vehicle_id, state)
        if problem:
            out.append(problem)
        return out

    def prearm_problem(self, vehicle_id: str, state: Any) -> str | None:
        """One line when the autopilot says it cannot arm (SYS_STATUS
        ``MAV_SYS_STATUS_PREARM_CHECK``); None when it can or does not say."""
        return None

    def prearm_refused(self, state: Any) -> bool:
        """The last SYS_STATUS says the vehicle cannot arm, whether or not that verdict
        counts yet (:func:`vehicles.state.prearm_verdict_due`)."""
        return False

    def prearm_awaited(self, state: Any) -> bool:
        """The autopilot says it cannot arm in a report from before its verdict counts: one
        that counts comes within :data:`vehicles.state.PREARM_SETTLE` s (the preflight waits
        for it, so that it decides on the autopilot's verdict whatever the machine's load)."""
        return self.prearm_refused(state) and prearm_verdict_pending(state)

    @staticmethod
    def _recent_text(state: Any, *prefixes: str) -> str:
        """The last STATUSTEXT when it starts with one of ``prefixes`` (its reason), else ""."""
        text = (getattr(state, "statustext", "") or "").strip()
        return text if any(text.lower().startswith(p.lower()) for p in prefixes) else ""

    def _fence_action(self, action: str) -> int:
        try:
            return self.fence_actions[action]
        except KeyError:
            raise ValueError(f"fence action {action!r}: use one of "
                             f"{', '.join(sorted(self.fence_actions))}") from None

    #: short mode names some firmwares announce in STATUSTEXT ("Mode: HOLD") -> our names
    text_mode_aliases: ClassVar[dict[str, str]] = {}

    def mode_hint(self, text: str) -> str | None:
        """The mode a STATUSTEXT announces ("Mode: X"), "FAILSAFE" for a failsafe report,
        else None. Heartbeats come at 1 Hz on many autopilots; these texts come at once, so a
        takeover or failsafe is noticed within a setpoint period."""
        m = _MODE_TEXT.match(text.strip())
        if m:
            name = m.group(1).upper()
            return self.text_mode_aliases.get(name, name)
        if "failsafe" in text.lower():
            return "FAILSAFE"
        return None

    # ---- shared implementations ----------------------------------------------------------
    def set_mode(self, cmd: Commander, mode: str, timeout: float = STATE_CONFIRMED_TIMEOUT,
                 attempts: int = 3) -> CommandResult:
        """``MAV_CMD_DO_SET_MODE``, confirmed by the ack or by a heartbeat reporting ``mode``
        (an ack lost on a lossy link; up to :data:`STATE_CONFIRMED_RETRIES` sends); a
        TEMPORARILY_REJECTED is tried again (0.3 s later), ``attempts`` times in all."""
        params = self.mode_params(mode)

        def send() -> CommandResult:
            return cmd.command_long(mavlink.MAV_CMD_DO_SET_MODE, params, timeout=timeout,
                                    retries=STATE_CONFIRMED_RETRIES,
                                    confirm=cmd.confirm_state(lambda st: st.mode == mode))

        for _ in range(attempts - 1):
            res = send()
            if res.result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                break
            cmd.link.clock_sleep(0.3)
        else:
            res = send()
        if not res.accepted:
            raise CommandError(cmd.name, res, f"mode {mode}")
        return res

    def enter_offboard(self, cmd: Commander, stream_age: Callable[[], float],
                       sleep: Callable[[float], None]) -> CommandResult:
        """Switch to offboard control once the setpoint stream has run long enough.

        ``stream_age()`` is how long (link-clock s) setpoints have been streamed to the
        vehicle; ``sleep(s)`` sleeps link-clock seconds.
        """
        if self.stream_before_offboard > 0:
            while stream_age() < self.stream_before_offboard + OFFBOARD_MARGIN:
                sleep(0.05)
        return self.set_mode(cmd, self.offboard_mode)

    def arm(self, cmd: Commander, timeout: float = 1.0) -> CommandResult:
        """Arm, confirmed by the ack or by a heartbeat with the armed flag (the same command
        re-sent with a new ``confirmation``, as the command protocol does; arming an armed
        vehicle is accepted by PX4 and ArduPilot): up to 8 sends in 8 s (an ack later than
        ``timeout`` still counts when it comes)."""
        return cmd.require(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), what="arming",
                           timeout=timeout, retries=STATE_CONFIRMED_RETRIES,
                           confirm=cmd.confirm_state(lambda st: st.armed))

    def disarm(self, cmd: Commander, force: bool = False) -> CommandResult:
        return cmd.require(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                           (0, FORCE_DISARM_MAGIC if force else 0), what="disarming",
                           timeout=STATE_CONFIRMED_TIMEOUT, retries=STATE_CONFIRMED_RETRIES,
                           confirm=cmd.confirm_state(lambda st: not st.armed))

    def land(self, cmd: Commander) -> CommandResult:
        return self.set_mode(cmd, self.land_mode)

    def rtl(self, cmd: Commander) -> CommandResult:
        return self.set_mode(cmd, self.rtl_mode)

    def hold(self, cmd: Commander) -> CommandResult:
        return self.set_mode(cmd, self.hold_mode)

    def request_message(self, cmd: Commander, msg_id: int) -> CommandResult:
        """``MAV_CMD_REQUEST_MESSAGE`` (one message now, e.g. GPS_GLOBAL_ORIGIN)."""
        return cmd.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, (msg_id,), retries=2)

    def request_telemetry(self, cmd: Commander, rates_hz: dict[int, float],
                          unanswered: list[int] | None = None) -> list[str]:
        """``MAV_CMD_SET_MESSAGE_INTERVAL`` for each message id; returns the refusals (the
        vehicle answered with a refusal). Ids that got no ack at all are appended to
        ``unanswered`` (the request may or may not have arrived: the driver asks again)."""
        refused = []
        for msg_id, hz in rates_hz.items():
            interval_us = 1e6 / hz if hz > 0 else -1
            res = cmd.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us),
                                   retries=3, timeout=0.5)
            if res.result is None:
                if unanswered is not None:
                    unanswered.append(msg_id)
                continue
            if not res.accepted:
                refused.append(f"{message_name(cmd.link.dialect, msg_id)}: {res.describe()}")
        return refused
