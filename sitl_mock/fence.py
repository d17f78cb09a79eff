"""The MAVLink mission protocol (upload, download, clear) and the geofence it carries.

Upload (https://mavlink.io/en/services/mission.html): the ground station sends MISSION_COUNT,
the vehicle asks for each item with MISSION_REQUEST_INT (seq 0..count-1), the ground station
answers MISSION_ITEM_INT, and the vehicle closes with MISSION_ACK (MAV_MISSION_ACCEPTED or an
error). A missing item is re-requested after a retry interval; the transfer is abandoned after
a timeout. Download: MISSION_REQUEST_LIST → MISSION_COUNT, then MISSION_REQUEST_INT →
MISSION_ITEM_INT per item, closed by the ground station's MISSION_ACK. MISSION_CLEAR_ALL
empties a list (ack ACCEPTED). Each ``mission_type`` (MISSION, FENCE, RALLY) is its own list.

Per flavour (what each autopilot does; repeats matter on a slow link, where both ends ask
again before the answer arrived):

* PX4 ``src/modules/mavlink/mavlink_mission.cpp`` (states IDLE, GETLIST = receiving an upload,
  SENDLIST = sending a download): the item it waits for is re-requested every 250 ms
  (MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT) and a transfer is dropped after 5 s without a
  message from its partner (MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT) with the STATUSTEXT
  "Operation timeout" and no ack. Receiving, an item with another ``seq`` than the one it
  waits for is ignored silently; a MISSION_COUNT from another system, or again once items
  came, is MAV_MISSION_ERROR; MISSION_REQUEST_LIST is ignored ("Mission download request
  ignored, already active", no ack). Idle, the item before ``_transfer_seq`` (the last item of
  the transfer just done: the ground station lost the ack) is acknowledged ACCEPTED again,
  any other item is MAV_MISSION_ERROR ("IGN MISSION_ITEM: No transfer"), a
  MISSION_REQUEST_INT is ignored. Sending a download, MISSION_REQUEST_INT must ask for the
  next item or the one before it (else MAV_MISSION_ERROR and the download ends), an item or a
  MISSION_COUNT is MAV_MISSION_ERROR ("Busy"), and the partner's MISSION_ACK ends it.
* ArduPilot ``MissionItemProtocol.cpp`` / ``GCS_Common.cpp`` (stateless downloads): re-request
  after 1 s, upload abandoned after 8 s with MISSION_ACK MAV_MISSION_OPERATION_CANCELLED; any
  item with another ``seq`` than the one it asked for (a repeat too) is answered
  MAV_MISSION_INVALID_SEQUENCE and the upload goes on; an upload from another system while
  one is running is MAV_MISSION_DENIED, as are MISSION_REQUEST_LIST and MISSION_REQUEST_INT
  during an upload; an item while no upload runs is MAV_MISSION_ERROR (a ground station that
  lost the final ack must read the list back to know).

Fence items (MAV_MISSION_TYPE_FENCE): MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION/EXCLUSION
(param1 = vertex count of its polygon, consecutive items), MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION/
EXCLUSION (param1 = radius), MAV_CMD_NAV_FENCE_RETURN_POINT; x/y are lat/lon in 1e-7 deg in
MAV_FRAME_GLOBAL(_INT) or GLOBAL_RELATIVE_ALT(_INT). A polygon whose vertex count does not match
its items is refused (PX4: MAV_MISSION_INVALID_PARAM1; ArduPilot: MAV_MISSION_INVALID).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

log = logging.getLogger("sitl_mock.fence")

# MAV_MISSION_TYPE
MISSION, FENCE, RALLY = 0, 1, 2
# MAV_CMD
CMD_FENCE_RETURN_POINT = 5000
CMD_POLY_INCLUSION = 5001
CMD_POLY_EXCLUSION = 5002
CMD_CIRCLE_INCLUSION = 5003
CMD_CIRCLE_EXCLUSION = 5004
FENCE_COMMANDS = (CMD_FENCE_RETURN_POINT, CMD_POLY_INCLUSION, CMD_POLY_EXCLUSION,
                  CMD_CIRCLE_INCLUSION, CMD_CIRCLE_EXCLUSION)
# MAV_FRAME
FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT = 0, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 5, 6
FENCE_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT,
                FRAME_GLOBAL_RELATIVE_ALT_INT)
# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE = 0, 1, 2, 3, 4
INVALID, INVALID_PARAM1, INVALID_SEQUENCE, DENIED, OPERATION_CANCELLED = 5, 6, 13, 14, 15


@dataclass(frozen=True)
class MissionItem:
    """One stored item, as MISSION_ITEM_INT carries it (x, y in 1e-7 deg for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int


@dataclass(frozen=True)
class ProtocolTiming:
    """Retry interval, transfer timeout and answers of a flavour's mission protocol
    (simulated s)."""

    retry_s: float
    timeout_s: float
    ack_on_timeout: bool  # ArduPilot: MISSION_ACK OPERATION_CANCELLED; PX4: a STATUSTEXT only
    bad_polygon_result: int
    max_items: int = 500
    #: PX4's state machine (GETLIST / SENDLIST / IDLE, the answers in the module docstring);
    #: False: ArduPilot's (uploads only, downloads stateless, refusals DENIED)
    px4: bool = False

    @property
    def reack_last_item(self) -> bool:
        """After a completed upload, its last item sent again is acknowledged again (PX4)."""
        return self.px4


PX4_TIMING = ProtocolTiming(retry_s=0.25, timeout_s=5.0, ack_on_timeout=False,
                            bad_polygon_result=INVALID_PARAM1, px4=True)
ARDUPILOT_TIMING = ProtocolTiming(retry_s=1.0, timeout_s=8.0, ack_on_timeout=True,
                                  bad_polygon_result=INVALID, max_items=255)


@dataclass
class _Upload:
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_progress: float = 0.0
    last_request: float = 0.0


@dataclass
class _Download:
    """PX4's SENDLIST state: the partner's download, ``seq`` the next item it may ask for."""

    src: tuple[int, int]
    mission_type: int
    count: int
    seq: int = 0
    last_recv: float = 0.0


class MissionProtocol:
    """Vehicle side of the mission protocol for all three lists.

    ``send(kind, **fields)`` emits MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ITEM /
    MISSION_COUNT / MISSION_ACK / STATUSTEXT (the autopilot encodes them); ``on_change(type)``
    is called after a list was replaced or cleared.
    """

    def __init__(self, timing: ProtocolTiming, send: Callable[..., None],
                 on_change: Callable[[int], None]) -> None:
        self.timing = timing
        self.send = send
        self.on_change = on_change
        self.lists: dict[int, list[MissionItem]] = {MISSION: [], FENCE: [], RALLY: []}
        self.upload: _Upload | None = None
        self.download: _Download | None = None  # PX4 only (SENDLIST)
        self.uploads_completed = 0
        #: PX4 ``_transfer_seq`` after the last transfer, with its partner and type: an item
        #: ``seq == transfer_seq - 1`` while idle is a repeat whose ack was lost
        self._last_transfer: tuple[tuple[int, int], int, int] | None = None

    @property
    def busy(self) -> bool:
        """A transfer is running (the autopilot calls :meth:`update` while it is)."""
        return self.upload is not None or self.download is not None

    # ------------------------------------------------------------------ incoming
    def handle_count(self, src: tuple[int, int], count: int, mission_type: int,
                     now: float) -> None:
        px4 = self.timing.px4
        if mission_type not in self.lists:
            self.send("ack", target=src, result=UNSUPPORTED, mission_type=mission_type)
            return
        if self.download is not None:  # PX4 SENDLIST: "WPM: IGN MISSION_COUNT: Busy"
            self.send("text", severity=2, text="WPM: IGN MISSION_COUNT: Busy")
            self.send("ack", target=src, result=ERROR, mission_type=mission_type)
            return
        up = self.upload
        if up is not None:
            if (up.sysid, up.compid) != src:  # another system uploading meanwhile
                self.send("ack", target=src, result=ERROR if px4 else DENIED,
                          mission_type=mission_type)
                return
            if px4:
                up.last_progress = now
                if up.items:  # PX4: "WPM: REJ. CMD: Busy", the transfer goes on
                    self.send("text", severity=2, text="WPM: REJ. CMD: Busy")
                    self.send("ack", target=src, result=ERROR, mission_type=up.mission_type)
                else:  # "our MISSION_REQUEST was lost, try again"
                    up.last_request = now
                    self._request(0)
                return
            # ArduPilot: the same system may restart its upload
        if count > self.timing.max_items:
            self.upload = None
            self.send("ack", target=src, result=NO_SPACE, mission_type=mission_type)
            self.send("text", severity=4,
                      text=f"Only {self.timing.max_items} items are supported")
            return
        if count == 0:
            self.upload = None
            self._replace(mission_type, [])
            self._last_transfer = (src, mission_type, 0)
            self.send("ack", target=src, result=ACCEPTED, mission_type=mission_type)
            return
        self.upload = _Upload(src[0], src[1], mission_type, count, [], now, now)
        self._request(0)

    def handle_item(self, src: tuple[int, int], item: MissionItem, now: float) -> None:
        px4 = self.timing.px4
        if self.download is not None:  # PX4 SENDLIST
            self.send("text", severity=2, text="IGN MISSION_ITEM: Busy")
            self.send("ack", target=src, result=ERROR, mission_type=item.mission_type)
            return
        up = self.upload
        if up is None:
            self._stray_item(src, item)
            return
        if (up.sysid, up.compid) != src:
            if px4:
                self.send("text", severity=2, text="REJ. MIS ITEM: partner id mismatch")
            else:
                self.send("ack", target=src, result=DENIED, mission_type=item.mission_type)
            return
        if item.mission_type != up.mission_type:
            self.send("ack", target=src, result=ERROR, mission_type=item.mission_type)
            return
        expected = len(up.items)
        if item.seq != expected:
            if px4:  # "Item sequence not expected, ignore item" (it asks again itself)
                up.last_progress = now
            else:  # ArduPilot: INVALID_SEQUENCE, its upload goes on
                self.send("ack", target=src, result=INVALID_SEQUENCE,
                          mission_type=up.mission_type)
            return
        result = self._check_item(item)
        if result != ACCEPTED:
            self.upload = None
            self.send("ack", target=src, result=result, mission_type=up.mission_type)
            return
        up.items.append(item)
        up.last_progress = now
        self._last_transfer = (src, up.mission_type, len(up.items))
        if len(up.items) < up.count:
            up.last_request = now
            self._request(len(up.items))
            return
        self.upload = None
        result = self._check_list(up.mission_type, up.items)
        if result == ACCEPTED:
            self._replace(up.mission_type, up.items)
            self.uploads_completed += 1
        self.send("ack", target=src, result=result, mission_type=up.mission_type)

    def _stray_item(self, src: tuple[int, int], item: MissionItem) -> None:
        """An item while no upload runs. PX4 ``handle_mission_item_both`` in IDLE: the item
        before ``_transfer_seq`` is a ground station that lost the final ack, acknowledged
        ACCEPTED again; anything else MAV_MISSION_ERROR. ArduPilot (``GCS_Common.cpp``: not
        receiving): MAV_MISSION_ERROR."""
        last = self._last_transfer
        if self.timing.reack_last_item and last is not None and last[0] == src and \
                last[1] == item.mission_type and item.seq == last[2] - 1:
            self.send("ack", target=src, result=ACCEPTED, mission_type=item.mission_type)
            return
        if self.timing.px4:
            self.send("text", severity=2, text="IGN MISSION_ITEM: No transfer")
        self.send("ack", target=src, result=ERROR, mission_type=item.mission_type)

    def handle_request_list(self, src: tuple[int, int], mission_type: int,
                            now: float = 0.0) -> None:
        px4 = self.timing.px4
        if mission_type not in self.lists:
            self.send("ack", target=src, result=UNSUPPORTED, mission_type=mission_type)
            return
        if self.upload is not None:
            if px4:  # no ack
                self.send("text", severity=6,
                          text="Mission download request ignored, already active")
            else:
                self.send("ack", target=src, result=DENIED, mission_type=mission_type)
            return
        count = len(self.lists[mission_type])
        if px4:
            dl = self.download
            if dl is not None and (dl.src, dl.mission_type) != (src, mission_type) and \
                    dl.seq != dl.count:  # another partner's download not yet through
                self.send("text", severity=6,
                          text="Mission download request ignored, already active")
                return
            self.download = _Download(src, mission_type, count, 0, now)
        self.send("count", target=src, count=count, mission_type=mission_type)

    def handle_request(self, src: tuple[int, int], seq: int, mission_type: int,
                       as_int: bool, now: float = 0.0) -> None:
        if mission_type not in self.lists:
            self.send("ack", target=src, result=UNSUPPORTED, mission_type=mission_type)
            return
        if self.timing.px4:
            self._px4_request(src, seq, mission_type, as_int, now)
            return
        if self.upload is not None:
            self.send("ack", target=src, result=DENIED, mission_type=mission_type)
            return
        items = self.lists[mission_type]
        if not 0 <= seq < len(items):
            self.send("ack", target=src, result=INVALID_SEQUENCE, mission_type=mission_type)
            return
        self.send("item_int" if as_int else "item", target=src, item=items[seq])

    def _px4_request(self, src: tuple[int, int], seq: int, mission_type: int, as_int: bool,
                     now: float) -> None:
        """PX4 ``handle_mission_request_both``: only in SENDLIST, the next item or the one
        before it again."""
        if self.upload is not None:
            self.send("text", severity=2, text="WPM: REJ. CMD: Busy")
            return
        dl = self.download
        if dl is None:
            return  # "Silently ignore this as some OSDs have buggy mission protocol ..."
        if dl.src != src:
            self.send("text", severity=2, text="WPM: REJ. CMD: partner id mismatch")
            return
        if mission_type != dl.mission_type:
            return  # "WPM: Unexpected mission type"
        dl.last_recv = now
        if seq == dl.seq and dl.seq < dl.count:
            dl.seq += 1
        elif seq != dl.seq - 1:
            self.download = None
            self.send("ack", target=src, result=ERROR, mission_type=mission_type)
            self.send("text", severity=2, text="WPM: REJ. CMD: Req. WP was unexpected")
            return
        items = self.lists[mission_type]
        if not 0 <= seq < len(items):  # the list changed meanwhile
            self.download = None
            self.send("ack", target=src, result=ERROR, mission_type=mission_type)
            self.send("text", severity=2, text="WPM: REJ. CMD: Req. WP was unexpected")
            return
        self._last_transfer = (src, mission_type, dl.seq)
        self.send("item_int" if as_int else "item", target=src, item=items[seq])

    def handle_ack(self, src: tuple[int, int], mission_type: int) -> None:
        """The ground station's MISSION_ACK: ends a PX4 download (SENDLIST → IDLE)."""
        dl = self.download
        if dl is not None and dl.src == src and dl.mission_type == mission_type:
            self.download = None

    def handle_clear_all(self, src: tuple[int, int], mission_type: int) -> None:
        types = list(self.lists) if mission_type == 255 else [mission_type]  # 255: ALL
        if any(t not in self.lists for t in types):
            self.send("ack", target=src, result=UNSUPPORTED, mission_type=mission_type)
            return
        if self.busy:
            if self.timing.px4:  # "WPM: IGN CLEAR CMD: Busy", no ack
                self.send("text", severity=2, text="WPM: IGN CLEAR CMD: Busy")
            else:
                self.send("ack", target=src, result=ERROR, mission_type=mission_type)
            return
        for t in types:
            self._replace(t, [])
        self.send("ack", target=src, result=ACCEPTED, mission_type=mission_type)

    # ------------------------------------------------------------------ time
    def update(self, now: float) -> None:
        """Re-request a missing item after the retry interval; give up after the timeout."""
        dl = self.download
        if dl is not None and now - dl.last_recv > self.timing.timeout_s:
            self.download = None  # PX4: the partner's MISSION_ACK never came
            self.send("text", severity=2, text="Operation timeout")
        up = self.upload
        if up is None:
            return
        if now - up.last_progress > self.timing.timeout_s:
            self.upload = None
            log.info("mission upload (type %d) timed out after %d/%d items", up.mission_type,
                     len(up.items), up.count)
            if self.timing.ack_on_timeout:
                self.send("ack", target=(up.sysid, up.compid), result=OPERATION_CANCELLED,
                          mission_type=up.mission_type)
            else:
                self.send("text", severity=2, text="Operation timeout")
            return
        if now - up.last_request >= self.timing.retry_s:
            up.last_request = now
            self._request(len(up.items))

    # ------------------------------------------------------------------ internals
    def _request(self, seq: int) -> None:
        up = self.upload
        assert up is not None
        self.send("request_int", target=(up.sysid, up.compid), seq=seq,
                  mission_type=up.mission_type)

    def _replace(self, mission_type: int, items: list[MissionItem]) -> None:
        self.lists[mission_type] = list(items)
        self.on_change(mission_type)

    @staticmethod
    def _check_item(item: MissionItem) -> int:
        if item.mission_type != FENCE:
            return ACCEPTED
        if item.command not in FENCE_COMMANDS:
            return UNSUPPORTED
        if item.frame not in FENCE_FRAMES:
            return UNSUPPORTED_FRAME
        if not (-900_000_000 <= item.x <= 900_000_000 and -1_800_000_000 <= item.y
                <= 1_800_000_000):
            return INVALID
        if item.command in (CMD_POLY_INCLUSION, CMD_POLY_EXCLUSION) and not (
                math.isfinite(item.param1) and item.param1 >= 3):
            return INVALID_PARAM1
        if item.command in (CMD_CIRCLE_INCLUSION, CMD_CIRCLE_EXCLUSION) and not (
                math.isfinite(item.param1) and item.param1 > 0):
            return INVALID_PARAM1
        return ACCEPTED

    def _check_list(self, mission_type: int, items: list[MissionItem]) -> int:
        if mission_type != FENCE:
            return ACCEPTED
        try:
            polygons_from_items(items)
        except ValueError as exc:
            log.info("fence refused: %s", exc)
            return self.timing.bad_polygon_result
        return ACCEPTED


@dataclass(frozen=True)
class FenceShape:
    """A geofence area in geodetic degrees: a polygon (vertices) or a circle (centre, radius)."""

    inclusion: bool
    vertices: tuple[tuple[float, float], ...] = ()  # (lat, lon) deg
    centre: tuple[float, float] | None = None
    radius: float = 0.0


def polygons_from_items(items: list[MissionItem]) -> list[FenceShape]:
    """Group fence items into shapes; raises ValueError for an inconsistent vertex count."""
    shapes: list[FenceShape] = []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (CMD_POLY_INCLUSION, CMD_POLY_EXCLUSION):
            n = int(round(it.param1))
            group = items[i:i + n]
            if n < 3 or len(group) < n or any(
                    g.command != it.command or int(round(g.param1)) != n for g in group):
                raise ValueError(f"polygon at item {i}: {n} vertices announced, "
                                 f"items {i}..{i + n - 1} do not match")
            shapes.append(FenceShape(it.command == CMD_POLY_INCLUSION,
                                     tuple((g.x * 1e-7, g.y * 1e-7) for g in group)))
            i += n
        elif it.command in (CMD_CIRCLE_INCLUSION, CMD_CIRCLE_EXCLUSION):
            shapes.append(FenceShape(it.command == CMD_CIRCLE_INCLUSION, (),
                                     (it.x * 1e-7, it.y * 1e-7), float(it.param1)))
            i += 1
        else:
            i += 1  # return point
    return shapes


@dataclass
class LocalFence:
    """Fence shapes projected to the vehicle's local NED frame (north, east in metres)."""

    polygons: list[tuple[bool, list[tuple[float, float]]]] = field(default_factory=list)
    circles: list[tuple[bool, tuple[float, float], float]] = field(default_factory=list)

    @classmethod
    def from_shapes(cls, shapes: list[FenceShape], project: Callable[[float, float], tuple]
                    ) -> LocalFence:
        fence = cls()
        for s in shapes:
            if s.vertices:
                fence.polygons.append((s.inclusion, [project(la, lo) for la, lo in s.vertices]))
            elif s.centre is not None:
                fence.circles.append((s.inclusion, project(*s.centre), s.radius))
        return fence

    @property
    def empty(self) -> bool:
        return not self.polygons and not self.circles

    def breached(self, n: float, e: float) -> bool:
        """Outside every inclusion area (if any) or inside an exclusion area."""
        incl = [inside_polygon(n, e, poly) for inc, poly in self.polygons if inc]
        incl += [math.hypot(n - c[0], e - c[1]) <= r for inc, c, r in self.circles if inc]
        if incl and not all(incl):
            return True  # PX4 and ArduPilot intersect inclusion areas by default
        for inc, poly in self.polygons:
            if not inc and inside_polygon(n, e, poly):
                return True
        for inc, c, r in self.circles:
            if not inc and math.hypot(n - c[0], e - c[1]) < r:
                return True
        return False

    def distance_outside(self, n: float, e: float) -> float:
        """How far (m) the point is outside the inclusion polygons (0 inside)."""
        worst = 0.0
        for inc, poly in self.polygons:
            if inc and not inside_polygon(n, e, poly):
                worst = max(worst, distance_to_polygon(n, e, poly))
        for inc, c, r in self.circles:
            if inc:
                worst = max(worst, math.hypot(n - c[0], e - c[1]) - r)
        return worst


def inside_polygon(x: float, y: float, poly: list[tuple[float, float]]) -> bool:
    """Even-odd ray casting (a point on an edge counts as inside)."""
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if _on_segment(x, y, x1, y1, x2, y2):
            return True
        if (y1 > y) != (y2 > y):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if xc > x:
                inside = not inside
    return inside


def _on_segment(x: float, y: float, x1: float, y1: float, x2: float, y2: float) -> bool:
    return _segment_distance(x, y, x1, y1, x2, y2) < 1e-6


def _segment_distance(x: float, y: float, x1: float, y1: float, x2: float, y2: float) -> float:
    dx, dy = x2 - x1, y2 - y1
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, ((x - x1) * dx + (y - y1) * dy) / L2))
    return math.hypot(x - (x1 + t * dx), y - (y1 + t * dy))


def distance_to_polygon(x: float, y: float, poly: list[tuple[float, float]]) -> float:
    n = len(poly)
    return min(_segment_distance(x, y, *poly[i], *poly[(i + 1) % n]) for i in range(n))
