"""The geofence on the autopilot: upload with the mission protocol, read back, compare.

Contract K3: the mission workspace box is the fence — an inclusion polygon of its four
horizontal corners (``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION`` items, ``MAV_FRAME_GLOBAL``,
param1 = vertex count, x/y = latitude/longitude × 1e7) plus the workspace's top as the
autopilot's altitude ceiling, a parameter in metres above the vehicle's home (PX4
``GF_MAX_VER_DIST``, ArduPilot ``FENCE_ALT_MAX``; the per-flavour parameters are in
:mod:`vehicles.autopilots`).

Mission protocol (mavlink.io/en/services/mission.html), ``mission_type = MAV_MISSION_TYPE_FENCE``:

* upload: ``MISSION_COUNT`` → the vehicle asks for each item (``MISSION_REQUEST_INT``, or the
  deprecated ``MISSION_REQUEST``) → ``MISSION_ITEM_INT`` → … → ``MISSION_ACK`` (result),
  taken once every item was sent at least once; a missing request is answered by re-sending
  the count (before the first) or the item asked for last; a final ack that never comes
  (lost on the way back) leaves the read-back to decide;
* download: ``MISSION_REQUEST_LIST`` → ``MISSION_COUNT`` → ``MISSION_REQUEST_INT(seq)`` →
  ``MISSION_ITEM_INT`` for each → our ``MISSION_ACK``; late answers to the upload (its ack
  repeated, errors for repeated items) are not taken for the vehicle's answer
  (:class:`MissionClient` says what PX4 and ArduPilot answer to repeats).

Every step waits ``timeout`` s (link clock) and is tried ``retries`` times; failures raise
:class:`FenceError` with one line naming the vehicle and the step.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehicles.frames import Geodetic, GeodeticLike, box_corners_geodetic, height_above
from vehicles.link import MavLink, Subscription, mavlink

log = logging.getLogger(__name__)

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
VERTEX_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
FRAME_GLOBAL = mavlink.MAV_FRAME_GLOBAL
_GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
#: waits for the final MISSION_ACK (the last item re-sent after each) before reading back
FINAL_ACK_TRIES = 3
#: m the ceiling parameter may differ from "workspace top − home altitude" before it is set
#: again (PX4 moves its home in steps over 1 m: :meth:`FenceSpec.ceiling_above`)
CEILING_TOLERANCE = 0.2
#: m: the least ceiling ever set (0 turns PX4's and ArduPilot's altitude fence off)
CEILING_MIN = 0.5


class FenceError(RuntimeError):
    """The fence could not be uploaded, read back or enabled; one line."""


@dataclass(frozen=True)
class FenceItem:
    """One fence mission item as it travels (MISSION_ITEM_INT fields that matter)."""

    command: int
    param1: float
    lat_e7: int
    lon_e7: int
    frame: int = FRAME_GLOBAL

    def matches(self, other: FenceItem) -> bool:
        """Same command, vertex count and position (±1e-7°: MISSION_ITEM float rounding)."""
        return (self.command == other.command and abs(self.param1 - other.param1) < 1e-3
                and abs(self.lat_e7 - other.lat_e7) <= 1 and abs(self.lon_e7 - other.lon_e7) <= 1
                and other.frame in _GLOBAL_FRAMES)

    def describe(self) -> str:
        return (f"vertex {self.lat_e7 / 1e7:.7f}, {self.lon_e7 / 1e7:.7f} "
                f"(command {self.command}, param1 {self.param1:g})")


@dataclass(frozen=True)
class FenceSpec:
    """An inclusion polygon (geodetic vertices) and an altitude ceiling above home (m)."""

    vertices: tuple[Geodetic, ...]
    max_altitude: float
    #: the ceiling's altitude (m AMSL): ``max_altitude`` above the home it was placed for
    top_amsl: float = math.nan

    def __post_init__(self) -> None:
        if len(self.vertices) < 3:
            raise FenceError(f"a fence polygon needs at least 3 vertices, not "
                             f"{len(self.vertices)}")
        for v in self.vertices:
            if not (math.isfinite(v.lat) and math.isfinite(v.lon) and -90 <= v.lat <= 90
                    and -180 <= v.lon <= 180):
                raise FenceError(f"fence vertex {v} is not a position on Earth")
        if not (math.isfinite(self.max_altitude) and self.max_altitude > 0):
            raise FenceError(f"the fence ceiling {self.max_altitude:g} m is not above home")

    @classmethod
    def from_workspace(cls, origin: GeodeticLike, ws_min: Any, ws_max: Any,
                       home: GeodeticLike) -> FenceSpec:
        """K3: the workspace ``[ws_min, ws_max]`` (ENU m from ``origin``) for a vehicle whose
        home is ``home``: its four corners, and ``ws_max.z`` as height above that home."""
        try:
            vertices = box_corners_geodetic(origin, np.asarray(ws_min, float),
                                            np.asarray(ws_max, float))
        except ValueError as exc:
            raise FenceError(f"workspace: {exc}") from None
        ceiling = height_above(origin, float(np.asarray(ws_max, float)[2]), home)
        return cls(tuple(vertices), ceiling, float(home.alt) + ceiling)

    @staticmethod
    def ceiling_above(top_amsl: float, home_alt: float) -> float:
        """The ceiling parameter (m above home) that keeps the fence top at ``top_amsl`` for
        a home at ``home_alt`` (m AMSL), at least :data:`CEILING_MIN`.

        The autopilots measure the ceiling from their home: PX4 ``Geofence::
        isBelowMaxAltitude`` is ``alt − home.alt < GF_MAX_VER_DIST``, and PX4's commander
        moves home.alt in flight (``HomePosition::update``: for 120 s after takeoff, when its
        GNSS altitude and its baro disagree by over 1 m; 2.5–3.7 m in all on SIH), so a
        parameter set once before takeoff lets the fence top wander by as much."""
        return max(CEILING_MIN, top_amsl - home_alt)

    def items(self) -> list[FenceItem]:
        n = len(self.vertices)
        return [FenceItem(VERTEX_INCLUSION, float(n), int(round(v.lat * 1e7)),
                          int(round(v.lon * 1e7))) for v in self.vertices]


@dataclass(frozen=True)
class FenceReport:
    """What :func:`upload_fence` did: items uploaded and read back, parameters set."""

    vertices: int
    max_altitude: float
    parameters: dict[str, float]
    action: str
    top_amsl: float = math.nan  # the ceiling, m AMSL (FenceSpec.top_amsl)

    def describe(self) -> str:
        params = ", ".join(f"{k} {v:g}" for k, v in self.parameters.items())
        return (f"fence: {self.vertices}-vertex inclusion polygon, ceiling "
                f"{self.max_altitude:.1f} m above home, breach action {self.action} ({params})")


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT {result}"


def _mission_type(msg: Any) -> int:
    return int(getattr(msg, "mission_type", 0) or 0)


class _ItemStalled(Exception):
    """A download that got its count but no answer for an item: worth starting again."""


class MissionClient:
    """The mission protocol for one ``mission_type`` on one link (one transfer at a time).

    A slow or lossy link makes both ends repeat themselves, and the repeats arrive late, after
    the step they belonged to (PX4 re-requests an item every 250 ms, ArduPilot every 1 s, we
    re-send after ``timeout``). What each autopilot answers to such a repeat (PX4
    ``src/modules/mavlink/mavlink_mission.cpp``, ArduPilot ``GCS_Common.cpp`` /
    ``MissionItemProtocol.cpp``):

    * a request for an item: we answer every one, also one for an earlier item that crossed
      the later one (the vehicle asks again for the item it still expects, so a request for
      an earlier one is one it sent before our item arrived);
    * an item the vehicle already stored: PX4 ignores it during the transfer, and once the
      transfer is complete answers the last one with ``MISSION_ACK`` ACCEPTED again (the
      ground station may have lost the first) and any other with MAV_MISSION_ERROR;
      ArduPilot answers MAV_MISSION_INVALID_SEQUENCE during the transfer (which goes on) and
      MAV_MISSION_ERROR after it;
    * ``MISSION_REQUEST_LIST``: PX4 answers only ``MISSION_COUNT`` (it ignores a request while
      an upload runs); ArduPilot answers ``MISSION_COUNT``, or MAV_MISSION_DENIED while
      another upload runs, or MAV_MISSION_UNSUPPORTED for a list type it does not have.

    So the upload is acknowledged once every item was sent at least once, whatever order the
    requests came in, and the download takes a ``MISSION_ACK`` as its answer only when it is
    one of the refusals ``MISSION_REQUEST_LIST`` can get: a late repeat of the upload's
    ACCEPTED, or an ERROR / INVALID_SEQUENCE for a late item, is left behind.
    """

    #: MISSION_ACK results that refuse a download (the only ones ArduPilot answers a
    #: MISSION_REQUEST_LIST with; PX4 answers none); any other ack during a download is a late
    #: answer to an item of the upload before it
    DOWNLOAD_REFUSALS = frozenset({mavlink.MAV_MISSION_DENIED, mavlink.MAV_MISSION_UNSUPPORTED})
    #: of those, the ones that will not change by asking again
    FINAL_REFUSALS = frozenset({mavlink.MAV_MISSION_UNSUPPORTED})

    def __init__(self, link: MavLink, name: str = "", mission_type: int = FENCE,
                 timeout: float = 1.5, retries: int = 10) -> None:
        self.link = link
        self.name = name or link.name
        self.mission_type = mission_type
        self.timeout = timeout
        self.retries = retries

    def _ids(self) -> tuple[int, int]:
        return self.link.target_system or 1, self.link.target_component

    def upload(self, items: Sequence[FenceItem]) -> bool:
        """Upload ``items``; True when the vehicle acknowledged it (``MISSION_ACK`` ACCEPTED
        after every item was sent at least once), False when every item was sent and asked
        for but the final MISSION_ACK never came (lost on the way back), or came only as
        ArduPilot's / PX4's MAV_MISSION_ERROR to a last item we sent again after the transfer
        had closed: the caller must read the list back to know (:func:`compare`). Raises
        :class:`FenceError` for a refusal or a vehicle that stops asking.

        One function because the mission protocol is one exchange whose state (what was
        asked, what was sent again, which late acks to ignore) every branch reads."""
        link = self.link
        ts, tc = self._ids()
        mt = self.mission_type
        n = len(items)
        kinds = {"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"}
        with Subscription(link, kinds) as sub:
            def send_count() -> None:
                link.send(link.mav.mission_count_encode(ts, tc, n, mt))

            def send_item(seq: int) -> None:
                it = items[seq]
                link.send(link.mav.mission_item_int_encode(
                    ts, tc, seq, it.frame, it.command, 0, 0, it.param1, 0.0, 0.0, 0.0,
                    it.lat_e7, it.lon_e7, 0.0, mt))
                sends[seq] += 1

            sends = [0] * n  # how often each item went out
            asked: int | None = None  # the highest item the vehicle asked for
            refusal: int | None = None  # a transient refusal of the count (busy vehicle)
            send_count()
            misses = 0
            while True:
                msg = sub.get_until(link.clock.now() + self.timeout,
                                    lambda m: _mission_type(m) == mt)
                all_sent = all(sends)
                if msg is None:
                    misses += 1
                    if n and all_sent and asked == n - 1 and misses >= FINAL_ACK_TRIES:
                        log.info("%s: no MISSION_ACK after the last fence item; reading it "
                                 "back", self.name)
                        return False
                    if misses >= self.retries:
                        if refusal is not None and asked is None:
                            raise FenceError(f"{self.name}: fence upload refused: "
                                             f"{_result_name(refusal)} (after {self.retries} "
                                             f"tries)")
                        step = "the first item request" if asked is None else (
                            f"the request after item {asked}")
                        raise FenceError(f"{self.name}: fence upload: no answer ({step}) after "
                                         f"{self.retries} tries")
                    if asked is None:
                        send_count()
                    else:
                        send_item(asked)  # the item it is waiting for (or the last one)
                    continue
                if msg.get_type() == "MISSION_ACK":
                    result = int(msg.type)
                    if result == mavlink.MAV_MISSION_ACCEPTED:
                        if all_sent:
                            return True
                        # items not sent yet: an ack of an earlier transfer arriving late
                        log.debug("%s: fence upload: a late MISSION_ACK ACCEPTED before all "
                                  "items were sent: ignored", self.name)
                        continue
                    if result == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                        # ArduPilot's answer to a repeated item that crossed its next request;
                        # its transfer goes on
                        continue
                    if result == mavlink.MAV_MISSION_ERROR and n and all_sent and \
                            sends[n - 1] > 1:
                        # the last item sent again after the transfer closed (its ack lost):
                        # PX4 re-acknowledges, ArduPilot answers ERROR ("no transfer")
                        log.info("%s: MAV_MISSION_ERROR to a repeated last fence item; "
                                 "reading it back", self.name)
                        return False
                    if asked is None and result in (mavlink.MAV_MISSION_ERROR,
                                                    mavlink.MAV_MISSION_DENIED):
                        # busy with another transfer (PX4 ERROR, ArduPilot DENIED) or a late
                        # answer to an earlier one: ask again after the timeout
                        refusal = result
                        continue
                    raise FenceError(f"{self.name}: fence upload refused: "
                                     f"{_result_name(result)}")
                misses = 0
                seq = int(msg.seq)
                if not 0 <= seq < n:
                    raise FenceError(f"{self.name}: fence upload: the vehicle asked for item "
                                     f"{seq} of {n}")
                send_item(seq)
                asked = seq if asked is None else max(asked, seq)

    #: whole downloads tried when one stalls on an item: PX4 ends its SENDLIST on a request it
    #: did not expect (a late repeat that crossed a later one: MISSION_ACK ERROR, "Req. WP was
    #: unexpected") and then ignores every request silently; a new MISSION_REQUEST_LIST starts
    #: it again (``handle_mission_request_list`` in IDLE or SENDLIST)
    DOWNLOAD_ATTEMPTS = 3

    def download(self) -> list[FenceItem]:
        """Read the list back: ``MISSION_REQUEST_LIST`` → ``MISSION_COUNT``, then each item with
        ``MISSION_REQUEST_INT``, closed by our ``MISSION_ACK``; a download that stalls on an
        item is started again, ``DOWNLOAD_ATTEMPTS`` in all. Raises :class:`FenceError`."""
        for attempt in range(1, self.DOWNLOAD_ATTEMPTS + 1):
            try:
                return self._download_once()
            except _ItemStalled as exc:
                if attempt == self.DOWNLOAD_ATTEMPTS:
                    raise FenceError(str(exc)) from None
                log.info("%s; starting the download again", exc)
        raise AssertionError("unreachable")

    def _download_once(self) -> list[FenceItem]:
        link = self.link
        ts, tc = self._ids()
        mt = self.mission_type
        kinds = {"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"}
        with Subscription(link, kinds) as sub:
            count = None
            refusal: int | None = None
            for _ in range(self.retries):
                link.send(link.mav.mission_request_list_encode(ts, tc, mt))
                deadline = link.clock.now() + self.timeout
                while count is None:
                    msg = sub.get_until(deadline, lambda m: m.get_type() in (
                        "MISSION_COUNT", "MISSION_ACK") and _mission_type(m) == mt)
                    if msg is None:
                        break
                    if msg.get_type() == "MISSION_COUNT":
                        count = int(msg.count)
                    elif int(msg.type) in self.DOWNLOAD_REFUSALS:
                        refusal = int(msg.type)
                        if refusal in self.FINAL_REFUSALS:
                            raise FenceError(f"{self.name}: fence download refused: "
                                             f"{_result_name(refusal)}")
                    else:  # a late answer to the upload's items: not ours
                        log.debug("%s: fence download: a late MISSION_ACK %s ignored",
                                  self.name, _result_name(int(msg.type)))
                if count is not None:
                    break
            if count is None:
                if refusal is not None:
                    raise FenceError(f"{self.name}: fence download refused: "
                                     f"{_result_name(refusal)} (after {self.retries} "
                                     f"requests)")
                raise FenceError(f"{self.name}: fence download: no MISSION_COUNT after "
                                 f"{self.retries} requests")
            out: list[FenceItem] = []
            for seq in range(count):
                item = None
                for _ in range(self.retries):
                    link.send(link.mav.mission_request_int_encode(ts, tc, seq, mt))
                    item = sub.get_until(
                        link.clock.now() + self.timeout,
                        lambda m, s=seq: m.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM")
                        and _mission_type(m) == mt and int(m.seq) == s)
                    if item is not None:
                        break
                if item is None:
                    raise _ItemStalled(f"{self.name}: fence download: no item {seq} of {count} "
                                       f"after {self.retries} requests")
                if item.get_type() == "MISSION_ITEM":  # float degrees
                    lat, lon = int(round(item.x * 1e7)), int(round(item.y * 1e7))
                else:
                    lat, lon = int(item.x), int(item.y)
                out.append(FenceItem(int(item.command), float(item.param1), lat, lon,
                                     int(item.frame)))
            link.send(link.mav.mission_ack_encode(ts, tc, mavlink.MAV_MISSION_ACCEPTED, mt))
            return out


def compare(uploaded: Sequence[FenceItem], downloaded: Sequence[FenceItem], name: str) -> None:
    """Raise :class:`FenceError` naming the first difference."""
    if len(uploaded) != len(downloaded):
        raise FenceError(f"{name}: fence read back {len(downloaded)} items, uploaded "
                         f"{len(uploaded)}")
    for i, (a, b) in enumerate(zip(uploaded, downloaded, strict=True)):
        if not a.matches(b):
            raise FenceError(f"{name}: fence item {i} read back as {b.describe()}, uploaded "
                             f"{a.describe()}")
