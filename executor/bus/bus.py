"""The stlfleet status bus on Eclipse Zenoh (issue #6; message format in ``docs/bus.md``).

Every vehicle's state goes out at >= 5 Hz on ``stlfleet/<mission>/<vehicle>/status``, its events on
``.../events`` and each new trajectory on ``.../plan`` (:mod:`executor.bus.messages`). The monitor,
the replanner, ``executor watch`` and any second ground station read vehicle states from the bus
(through :class:`StatusCache`), never from in-process objects, so they all see the same thing.

Networking defaults (CONTRIBUTING: loopback only): peer mode, multicast scouting off, gossip on
(peers that reach a common node learn each other's loopback locators and connect directly),
shared memory off, and only explicit endpoints. :meth:`Bus.open` with neither ``listen`` nor
``connect`` uses a *rendezvous* on ``tcp/127.0.0.1:7447``: the first process on the machine
listens there, the others connect to it and mesh by gossip. ``executor bus`` runs a router there
(or wherever ``--listen`` says) for fleets spread over several machines.

Zenoh >= 1.9 routers no longer broker traffic between two *peers* that cannot reach each other
directly; a node that reaches the rest of the fleet only through a router on another machine
must open the bus with ``mode="client"`` (peer <-> router <-> client and client <-> router <->
client are routed).

Security (issue #11): with a :class:`executor.bus.auth.BusSecurity` the bus runs on TLS only,
with mutual certificate authentication and Zenoh's access control (only station certificates may
publish). Every message carries the publishing ``station`` and its per-flight ``session`` id;
subscribers can filter on them, and ``own=True`` accepts only messages this very :class:`Bus`
published: they carry an HMAC tag under a key that never leaves the process, and their ``seq``
must increase, so a forged or replayed message is refused even on the unauthenticated loopback
bus. Every payload is size- and depth-limited before it is decoded
(:func:`executor.bus.messages.check_payload`); refused ones are dropped, counted
(:attr:`Bus.dropped`) and reported once per key and reason.
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import json
import logging
import math
import re
import secrets
import socket
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from executor.bus.messages import (
    MAX_ANY_PAYLOAD_BYTES,
    MAX_PAYLOAD_BYTES,
    Battery,
    BusEvent,
    BusMessageError,
    LinkHealth,
    PayloadRejected,
    Progress,
    TrajectoryMessage,
    VehicleStatus,
    check_payload,
)

if TYPE_CHECKING:
    import zenoh

    from executor.bus.auth import BusSecurity

log = logging.getLogger(__name__)

KEY_ROOT = "stlfleet"
STREAMS = ("status", "events", "plan")
Stream = Literal["status", "events", "plan"]
Mode = Literal["peer", "client", "router"]
DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"
DEFAULT_TLS_ENDPOINT = f"tls/127.0.0.1:{DEFAULT_PORT}"
EPHEMERAL_TLS_LOOPBACK = "tls/127.0.0.1:0"
WILDCARD = "*"
# zenoh drops (reassembled) messages larger than this before they reach Python at all
ZENOH_MAX_MESSAGE_BYTES = MAX_ANY_PAYLOAD_BYTES + 64 * 1024
# bounded bookkeeping, whatever keys a flood invents
STATUS_QUEUE_BATCHES = 16  # zenoh tx queue batches of the DATA priority (statuses), max 16
MAX_CACHE_ENTRIES = 1024
MAX_REPORTED_KEYS = 1024

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
_ENDPOINT_RE = re.compile(r"^(?P<proto>[a-z][a-z0-9\-]*)/(?P<addr>[^#?\s]+)(?P<rest>[#?]\S*)?$")
_HOSTPORT_RE = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[^:\[\]]+):(?P<port>\d{1,5})$")
_IP_PROTOCOLS = {"tcp", "udp", "tls", "quic", "ws"}


class BusError(RuntimeError):
    """The bus could not be opened or used; ``str()`` is one line."""


# --------------------------------------------------------------------------- names and endpoints


def validate_name(name: str, what: str = "name", *, wildcard: bool = False) -> str:
    """A mission or vehicle name usable as one key-expression chunk: ``[A-Za-z0-9_.-]+``."""
    if wildcard and name == WILDCARD:
        return name
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ValueError(f"{what} {name!r}: use letters, digits, '_', '-' or '.' only")
    return name


def new_session_id() -> str:
    """A fresh per-flight session id: 16 random lowercase hex characters."""
    return secrets.token_hex(8)


def default_station_id() -> str:
    """This machine's station id: its host name cut to a valid name, or ``station``."""
    name = re.sub(r"[^A-Za-z0-9_.\-]+", "-", socket.gethostname()).strip("-.")[:32]
    return name or "station"


def key_expr(mission: str, vehicle: str, stream: str) -> str:
    """``stlfleet/<mission>/<vehicle>/<stream>``; ``*`` is allowed for mission and vehicle."""
    if stream not in STREAMS:
        raise ValueError(f"stream {stream!r}: expected one of {STREAMS}")
    validate_name(mission, "mission", wildcard=True)
    validate_name(vehicle, "vehicle", wildcard=True)
    return f"{KEY_ROOT}/{mission}/{vehicle}/{stream}"


def parse_key(key: str) -> tuple[str, str, str] | None:
    """``(mission, vehicle, stream)`` of a bus key expression, ``None`` if it is not one."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != KEY_ROOT or parts[3] not in STREAMS:
        return None
    return parts[1], parts[2], parts[3]


def validate_endpoint(endpoint: str) -> str:
    """Check a Zenoh endpoint such as ``tcp/127.0.0.1:7447``; raises ValueError (one line)."""
    m = _ENDPOINT_RE.match(endpoint or "")
    if not m:
        raise ValueError(f"endpoint {endpoint!r}: expected <protocol>/<address>, "
                         "e.g. tcp/127.0.0.1:7447")
    if m["proto"] in _IP_PROTOCOLS:
        hp = _HOSTPORT_RE.match(m["addr"])
        if not hp or not 0 <= int(hp["port"]) <= 65535:
            raise ValueError(f"endpoint {endpoint!r}: expected {m['proto']}/<host>:<port>")
    return endpoint


def is_loopback_endpoint(endpoint: str) -> bool:
    """True if the endpoint names a loopback address (127.0.0.0/8, ::1, localhost)."""
    m = _ENDPOINT_RE.match(endpoint or "")
    if not m:
        return False
    if m["proto"] not in _IP_PROTOCOLS:
        return m["proto"].startswith("unix")
    hp = _HOSTPORT_RE.match(m["addr"])
    if not hp:
        return False
    host = hp["host"].strip("[]").lower()
    return host.startswith("127.") or host in ("::1", "localhost")


def endpoint_port(endpoint: str) -> int | None:
    """The port of an IP endpoint, ``None`` otherwise."""
    m = _ENDPOINT_RE.match(endpoint or "")
    hp = _HOSTPORT_RE.match(m["addr"]) if m else None
    return int(hp["port"]) if hp else None


# --------------------------------------------------------------------------- zenoh config


def default_endpoint(security: BusSecurity | None = None) -> str:
    """The loopback rendezvous: ``tcp/127.0.0.1:7447``, or ``tls/...`` on the secure bus."""
    return DEFAULT_TLS_ENDPOINT if security is not None else DEFAULT_ENDPOINT


def check_endpoints(endpoints: Iterable[str], security: BusSecurity | None) -> None:
    """Validate endpoints; the authenticated bus accepts ``tls/`` ones only (ValueError)."""
    for ep in endpoints:
        validate_endpoint(ep)
        if security is not None and not ep.startswith("tls/"):
            raise ValueError(f"endpoint {ep!r}: the authenticated bus uses tls/ endpoints "
                             f"(e.g. {DEFAULT_TLS_ENDPOINT})")


def zenoh_config_dict(
    mode: Mode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    gossip: bool = True,
    security: BusSecurity | None = None,
) -> dict[str, Any]:
    """The stlfleet Zenoh configuration as a plain dict (JSON5-compatible).

    Multicast scouting is off and only the given endpoints are used, so nothing but what the
    caller names is ever bound or dialled. Gossip lets peers that share a node find each other.
    A failed ``connect`` does not abort a peer or router: it keeps retrying in the background.
    Zenoh itself drops messages above :data:`ZENOH_MAX_MESSAGE_BYTES`.

    With ``security``: TLS links only (``transport/link/protocols: ["tls"]``), mutual
    certificate authentication, and the access-control list of
    :func:`executor.bus.auth.bus_access_control` (stations publish, clients subscribe).
    """
    check_endpoints((*listen, *connect), security)
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"mode {mode!r}: expected peer, client or router")
    link: dict[str, Any] = {
        "rx": {"max_message_size": ZENOH_MAX_MESSAGE_BYTES},
        # statuses are DROP-on-congestion: zenoh drops one when no batch of its priority is
        # free within 1 ms. The default 2 DATA batches are used up by a single fleet tick when
        # the TX thread is starved of CPU (measured: 1-3 statuses of 60 lost in half the runs at
        # load 5-7 on 2 cores; 0 in 6 runs with 16);
        # 16 batches (lazily allocated) absorb that without ever blocking the flight loop
        "tx": {"queue": {"size": {"data": STATUS_QUEUE_BATCHES}}},
    }
    config: dict[str, Any] = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect), "exit_on_failure": mode == "client"},
        "scouting": {
            "multicast": {"enabled": False},
            "gossip": {"enabled": bool(gossip) and mode != "client", "multihop": False},
        },
        "transport": {"shared_memory": {"enabled": False}, "link": link},
        "adminspace": {"enabled": False},
    }
    if security is not None:
        link.update(security.tls_config())
        config["access_control"] = security.access_control()
    return config


def zenoh_config(
    mode: Mode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    gossip: bool = True,
    security: BusSecurity | None = None,
) -> zenoh.Config:
    """:func:`zenoh_config_dict` as a :class:`zenoh.Config` (via ``Config.from_json5``)."""
    import zenoh

    return zenoh.Config.from_json5(
        json.dumps(zenoh_config_dict(mode, listen, connect, gossip=gossip, security=security))
    )


def _short(text: str, limit: int = 40) -> str:
    text = repr(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _short_zerror(exc: BaseException) -> str:
    """First clause of a ZError message, without the Rust source locations."""
    text = str(exc).replace("\n", " ")
    text = re.sub(r"\s+at /\S+", "", text)
    return text.strip()


def open_session(
    mode: Mode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    gossip: bool = True,
    security: BusSecurity | None = None,
) -> zenoh.Session:
    """Open a Zenoh session with :func:`zenoh_config`; failures raise :class:`BusError`."""
    import zenoh

    config = zenoh_config(mode, listen, connect, gossip=gossip, security=security)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        secure = f" as {security.name!r} (TLS)" if security is not None else ""
        raise BusError(f"cannot open zenoh {mode}{secure} (listen {list(listen)}, connect "
                       f"{list(connect)}): {_short_zerror(exc)}") from exc


# --------------------------------------------------------------------------- caches


@dataclass(frozen=True)
class CachedStatus:
    """The latest status of one vehicle as received, with reception statistics.

    ``received_wall`` [s, Unix] and ``received_mono`` [s, ``time.monotonic``] are when it
    arrived, ``rate_hz`` the arrival rate over the cache window, ``count`` the messages received,
    ``missed`` the gaps in ``seq``, ``latency_s`` = ``received_wall - status.wall_time`` (needs
    synchronised clocks across machines).
    """

    status: VehicleStatus
    received_wall: float
    received_mono: float
    count: int
    missed: int
    rate_hz: float
    latency_s: float | None

    @property
    def vehicle(self) -> str:
        return self.status.vehicle

    @property
    def mission(self) -> str:
        return self.status.mission

    @property
    def station(self) -> str:
        return self.status.station

    @property
    def session(self) -> str:
        return self.status.session

    def age(self, now_mono: float | None = None) -> float:
        """Seconds since this status arrived."""
        return (time.monotonic() if now_mono is None else now_mono) - self.received_mono


class _Entry:
    __slots__ = ("status", "received_wall", "received_mono", "count", "missed", "times",
                 "latency_s")

    def __init__(self) -> None:
        self.status: VehicleStatus | None = None
        self.received_wall = 0.0
        self.received_mono = 0.0
        self.count = 0
        self.missed = 0
        self.times: collections.deque[float] = collections.deque()
        self.latency_s: float | None = None


class StatusCache:
    """Latest :class:`VehicleStatus` per (mission, vehicle, session), fed by a subscription.

    Thread-safe: zenoh calls :meth:`update` from its own threads while the monitor reads.
    The rate estimate over the last ``window_s`` seconds is
    ``(n - 1) / max(t_now - t_first, t_last - t_first)`` for the ``n`` arrivals in the window,
    so it decays to 0 when a vehicle goes silent. Two sessions publishing the same vehicle
    (two ground stations, or a forger) are kept apart; at most ``max_entries`` are kept, later
    newcomers are counted in :attr:`overflow` and dropped.
    """

    def __init__(self, window_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time,
                 max_entries: int = MAX_CACHE_ENTRIES) -> None:
        if window_s <= 0:
            raise ValueError("window_s must be positive")
        self.window_s = float(window_s)
        self._clock = clock
        self._wall = wall_clock
        self._lock = threading.Lock()
        self._entries: dict[tuple[str, str, str], _Entry] = {}
        self.max_entries = int(max_entries)
        self.overflow = 0

    def update(self, status: VehicleStatus, *, received_mono: float | None = None,
               received_wall: float | None = None) -> None:
        """Record a received status (the subscription callback)."""
        mono = self._clock() if received_mono is None else received_mono
        wall = self._wall() if received_wall is None else received_wall
        key = (status.mission, status.vehicle, status.session)
        with self._lock:
            e = self._entries.get(key)
            if e is None:
                if len(self._entries) >= self.max_entries:
                    self.overflow += 1
                    return
                e = self._entries[key] = _Entry()
            prev = e.status
            if prev is not None:
                gap = status.seq - prev.seq
                if gap > 1:
                    e.missed += gap - 1
                elif gap <= 0:  # publisher restarted: a new sequence
                    log.debug("status %s/%s (session %s): seq %d after %d, publisher "
                              "restarted", *key, status.seq, prev.seq)
            e.status = status
            e.received_mono = mono
            e.received_wall = wall
            e.count += 1
            e.times.append(mono)
            while e.times and e.times[0] < mono - self.window_s:
                e.times.popleft()
            e.latency_s = (wall - status.wall_time) if status.wall_time is not None else None

    __call__ = update

    def _rate(self, e: _Entry, now: float) -> float:
        times = [t for t in e.times if t >= now - self.window_s]
        if len(times) < 2:
            return 0.0
        span = max(now - times[0], times[-1] - times[0])
        return (len(times) - 1) / span if span > 0 else 0.0

    def _cached(self, e: _Entry, now: float) -> CachedStatus:
        assert e.status is not None
        return CachedStatus(e.status, e.received_wall, e.received_mono, e.count, e.missed,
                            self._rate(e, now), e.latency_s)

    def get(self, vehicle: str, mission: str | None = None,
            session: str | None = None) -> CachedStatus | None:
        """Latest status of ``vehicle`` (in ``mission`` and ``session`` if given, else the most
        recent of any)."""
        now = self._clock()
        with self._lock:
            found = [e for (m, v, s), e in self._entries.items()
                     if v == vehicle and (mission is None or m == mission)
                     and (session is None or s == session)]
            if not found:
                return None
            return self._cached(max(found, key=lambda e: e.received_mono), now)

    def snapshot(self) -> list[CachedStatus]:
        """All vehicles' latest statuses, sorted by (mission, vehicle, session)."""
        now = self._clock()
        with self._lock:
            return [self._cached(self._entries[k], now) for k in sorted(self._entries)]

    def vehicles(self) -> list[str]:
        """Vehicle names seen so far (sorted, de-duplicated across missions)."""
        with self._lock:
            return sorted({v for _, v, _s in self._entries})

    def rate(self, vehicle: str, mission: str | None = None,
             session: str | None = None) -> float:
        """Arrival rate [Hz] of ``vehicle``'s status over the window (0 if unknown)."""
        c = self.get(vehicle, mission, session)
        return c.rate_hz if c else 0.0

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)


@dataclass(frozen=True)
class ReceivedEvent:
    """A :class:`BusEvent` and its arrival time [s, Unix]."""

    event: BusEvent
    received_wall: float


class EventLog:
    """The last ``maxlen`` events received, oldest first (thread-safe)."""

    def __init__(self, maxlen: int = 100, wall_clock: Callable[[], float] = time.time) -> None:
        self._events: collections.deque[ReceivedEvent] = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._wall = wall_clock
        self.total = 0

    def append(self, event: BusEvent) -> None:
        with self._lock:
            self._events.append(ReceivedEvent(event, self._wall()))
            self.total += 1

    __call__ = append

    def recent(self, n: int | None = None) -> list[ReceivedEvent]:
        with self._lock:
            items = list(self._events)
        return items if n is None else items[-n:] if n > 0 else []


class PlanCache:
    """Latest :class:`TrajectoryMessage` per (mission, vehicle), highest ``plan_version`` wins
    (at most ``max_entries`` vehicles; later newcomers are counted in :attr:`overflow`)."""

    def __init__(self, max_entries: int = MAX_CACHE_ENTRIES) -> None:
        self._plans: dict[tuple[str, str], TrajectoryMessage] = {}
        self._lock = threading.Lock()
        self.max_entries = int(max_entries)
        self.overflow = 0

    def update(self, plan: TrajectoryMessage) -> None:
        key = (plan.mission, plan.vehicle)
        with self._lock:
            old = self._plans.get(key)
            if old is None and len(self._plans) >= self.max_entries:
                self.overflow += 1
                return
            if old is None or plan.plan_version >= old.plan_version:
                self._plans[key] = plan

    __call__ = update

    def get(self, vehicle: str, mission: str | None = None) -> TrajectoryMessage | None:
        with self._lock:
            found = [p for (m, v), p in self._plans.items()
                     if v == vehicle and (mission is None or m == mission)]
        return max(found, key=lambda p: p.plan_version) if found else None


# --------------------------------------------------------------------------- the bus


class Subscription:
    """A declared subscriber; :meth:`close` undeclares it (idempotent)."""

    def __init__(self, bus: Bus, subscriber: Any, key: str) -> None:
        self._bus = bus
        self._subscriber = subscriber
        self.key = key

    def close(self) -> None:
        sub, self._subscriber = self._subscriber, None
        if sub is None:
            return
        self._bus._forget(self)
        try:
            sub.undeclare()
        except Exception as exc:  # session already closed
            log.debug("undeclare %s: %s", self.key, exc)

    @property
    def closed(self) -> bool:
        return self._subscriber is None


_QOS = {
    # stream: (congestion control, priority, express)
    "status": ("DROP", "DATA", True),          # newest state matters; never stall the loop
    "events": ("BLOCK", "INTERACTIVE_HIGH", True),
    "plan": ("BLOCK", "DATA_HIGH", False),
}


AUTH_FIELD = "auth"
_AUTH_HEX = 32  # 128-bit HMAC-SHA256 tag, hex
_AUTH_PREFIX = b',"auth":"'
_AUTH_SUFFIX_LEN = len(_AUTH_PREFIX) + _AUTH_HEX + 2  # ,"auth":"<hex>"}

# reasons a received message is dropped (keys of Bus.dropped)
DROP_REASONS = ("size", "utf8", "depth", "json", "invalid", "key", "foreign", "replay",
                "session", "station")


class Bus:
    """A Zenoh session speaking the stlfleet bus protocol for one mission.

    Publishing uses one declared publisher per (vehicle, stream), created on first use. Every
    published message is stamped with ``mission``, ``seq``, ``station`` (this ground station's
    id), ``session`` (this flight's session id) and an ``auth`` tag: HMAC-SHA256 under a
    random key held only by this object, over the message text before the tag.

    Subscriptions check each payload's size before copying it out of zenoh, its UTF-8 and
    nesting depth before decoding it, then decode, filter and hand it to the callback on
    zenoh's threads. Refused payloads are dropped, counted in :attr:`dropped` (by reason, see
    :data:`DROP_REASONS`) and reported once per (key, reason): a log warning and the reject
    listeners (:meth:`add_reject_listener`). Callback exceptions are logged and never reach
    zenoh. A bus opened on mission ``"*"`` listens to every mission and cannot publish.
    """

    def __init__(self, session: zenoh.Session, mission: str, *, mode: Mode = "peer",
                 listen: Sequence[str] = (), connect: Sequence[str] = (),
                 owns_session: bool = True, station: str | None = None,
                 session_id: str | None = None, security: BusSecurity | None = None) -> None:
        self.session = session
        self.mission = validate_name(mission, "mission", wildcard=True)
        self.mode = mode
        self.listen = list(listen)
        self.connect = list(connect)
        self.security = security
        if station is None:
            station = security.name if security is not None else default_station_id()
        self.station = validate_name(station, "station")
        self.session_id = validate_name(session_id or new_session_id(), "session id")
        self._auth_key = secrets.token_bytes(32)
        self._owns_session = owns_session
        self._lock = threading.Lock()
        self._publishers: dict[tuple[str, str], Any] = {}
        self._seq: dict[tuple[str, str], int] = {}
        # one lock per (vehicle, stream): seq is stamped and put in order, so the own filter's
        # "seq must increase" never drops a genuine message published from two threads
        self._put_locks: dict[tuple[str, str], threading.Lock] = {}
        self._subscriptions: list[Subscription] = []
        self._reported: set[tuple[str, str]] = set()
        self._reject_listeners: list[Callable[[str, str, str], None]] = []
        self.dropped: collections.Counter[str] = collections.Counter()
        self._closed = False

    # ------------------------------------------------------------------ opening and closing

    @classmethod
    def open(
        cls,
        mission_name: str,
        connect: Sequence[str] | None = None,
        listen: Sequence[str] | None = None,
        mode: Mode = "peer",
        *,
        gossip: bool = True,
        rendezvous: str | None = None,
        security: BusSecurity | None = None,
        station: str | None = None,
        session_id: str | None = None,
    ) -> Bus:
        """Open the bus for ``mission_name`` (``"*"``: watch all missions, no publishing).

        - ``listen=None, connect=None`` (peer): listen on ``rendezvous`` (default loopback
          7447, ``tcp/``, or ``tls/`` with ``security``); if another process already holds
          it, listen on an ephemeral loopback port and connect to it instead. Everything on
          one machine then meshes with no configuration.
        - otherwise: exactly the given endpoints; ``listen=None`` means an ephemeral loopback
          port for peers (so gossip can mesh local peers) and nothing for clients.

        ``mode="client"`` needs ``connect`` and fails at once if it is unreachable; peers
        retry unreachable ``connect`` endpoints in the background.

        ``security`` (:class:`executor.bus.auth.BusSecurity`): TLS with mutual certificate
        authentication and access control; every endpoint must then be ``tls/``.
        ``station`` defaults to the certificate name (with ``security``) or the host name;
        ``session_id`` to a fresh random id (:func:`new_session_id`): pass the flight's own.
        """
        validate_name(mission_name, "mission", wildcard=True)
        if station is not None:
            validate_name(station, "station")
        if session_id is not None:
            validate_name(session_id, "session id")
        if mode == "client" and not connect:
            raise ValueError("mode 'client' needs at least one connect endpoint")
        secure = security is not None
        ephemeral = EPHEMERAL_TLS_LOOPBACK if secure else EPHEMERAL_LOOPBACK
        if connect is None and listen is None and mode == "peer":
            rendezvous = rendezvous or default_endpoint(security)
            check_endpoints([rendezvous], security)
            try:
                session = open_session("peer", [rendezvous], [], gossip=gossip,
                                       security=security)
                listen_eps, connect_eps = [rendezvous], []
                log.info("bus: hosting the rendezvous on %s", rendezvous)
            except BusError as exc:
                log.info("bus: rendezvous %s is taken (%s); joining it", rendezvous, exc)
                listen_eps, connect_eps = [ephemeral], [rendezvous]
                session = open_session("peer", listen_eps, connect_eps, gossip=gossip,
                                       security=security)
        else:
            connect_eps = list(connect or [])
            if listen is None:
                listen_eps = [] if mode == "client" else (
                    [default_endpoint(security)] if mode == "router" else [ephemeral])
            else:
                listen_eps = list(listen)
            check_endpoints((*listen_eps, *connect_eps), security)
            session = open_session(mode, listen_eps, connect_eps, gossip=gossip,
                                   security=security)
        try:
            bus = cls(session, mission_name, mode=mode, listen=listen_eps, connect=connect_eps,
                      station=station, session_id=session_id, security=security)
        except BaseException:
            session.close()
            raise
        log.info("bus %s open: mission %s, mode %s, listen %s, connect %s, station %s, "
                 "session %s%s", bus.zid, mission_name, mode, listen_eps, connect_eps,
                 bus.station, bus.session_id,
                 f", TLS as {security.name!r}" if security is not None else "")
        return bus

    @property
    def zid(self) -> str:
        """This session's Zenoh id."""
        try:
            return str(self.session.zid())
        except Exception:
            return "?"

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def secure(self) -> bool:
        """Whether this bus runs on authenticated TLS with access control."""
        return self.security is not None

    def info(self) -> dict[str, Any]:
        """Session id, mode, endpoints, identity and the peers/routers currently connected."""
        i = self.session.info
        return {
            "zid": self.zid,
            "mode": self.mode,
            "listen": list(self.listen),
            "connect": list(self.connect),
            "station": self.station,
            "session": self.session_id,
            "secure": self.secure,
            "peers": [str(z) for z in i.peers_zid()],
            "routers": [str(z) for z in i.routers_zid()],
        }

    def close(self) -> None:
        """Undeclare publishers and subscribers and close the session (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            publishers = list(self._publishers.values())
            subscriptions = list(self._subscriptions)
            self._publishers.clear()
        for sub in subscriptions:
            sub.close()
        for pub in publishers:
            try:
                pub.undeclare()
            except Exception as exc:
                log.debug("undeclare publisher: %s", exc)
        if self._owns_session:
            try:
                self.session.close()
            except Exception as exc:
                log.debug("close session: %s", exc)
        log.info("bus closed")

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ publishing

    def _publisher(self, vehicle: str, stream: Stream) -> Any:
        import zenoh

        if self.mission == WILDCARD:
            raise ValueError("a bus opened on mission '*' cannot publish")
        if self.security is not None and not self.security.is_station:
            raise BusError(f"certificate {self.security.name!r} is a client's: only stations "
                           f"({', '.join(self.security.stations)}) may publish")
        validate_name(vehicle, "vehicle")
        key = (vehicle, stream)
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                if self._closed:
                    raise BusError("bus is closed")
                pub = self._publishers.get(key)
                if pub is None:
                    cc, prio, express = _QOS[stream]
                    schema = {"status": VehicleStatus, "events": BusEvent,
                              "plan": TrajectoryMessage}[stream].SCHEMA
                    pub = self.session.declare_publisher(
                        key_expr(self.mission, vehicle, stream),
                        encoding=zenoh.Encoding.APPLICATION_JSON.with_schema(schema),
                        congestion_control=getattr(zenoh.CongestionControl, cc),
                        priority=getattr(zenoh.Priority, prio),
                        express=express,
                    )
                    self._publishers[key] = pub
        return pub

    def _tag(self, body: bytes) -> bytes:
        return hmac.new(self._auth_key, body, hashlib.sha256).hexdigest()[:_AUTH_HEX].encode()

    def _stamp(self, msg: VehicleStatus | BusEvent | TrajectoryMessage, stream: Stream) -> bytes:
        """The payload: JSON of ``msg`` stamped with mission, seq, station, session, wall
        time, and the ``auth`` tag appended as the last member."""
        if msg.mission and msg.mission != self.mission:
            raise ValueError(f"message for mission {msg.mission!r} on the bus of "
                             f"{self.mission!r}")
        data = msg.to_dict()
        data.pop(AUTH_FIELD, None)
        data["mission"] = self.mission
        data["station"] = self.station
        data["session"] = self.session_id
        seq = self._seq.get((msg.vehicle, stream), 0)  # under the (vehicle, stream) put lock
        self._seq[(msg.vehicle, stream)] = seq + 1
        data["seq"] = seq
        if data.get("wall_time") is None:
            data["wall_time"] = time.time()
        body = json.dumps(data, separators=(",", ":"), allow_nan=False).encode("utf-8")
        payload = body[:-1] + _AUTH_PREFIX + self._tag(body) + b'"}'
        limit = MAX_PAYLOAD_BYTES[stream]
        if len(payload) > limit:
            raise BusError(f"publish {stream} of {msg.vehicle}: {len(payload)} bytes, more "
                           f"than the {limit} receivers accept")
        return payload

    def is_own(self, payload: bytes) -> bool:
        """Whether ``payload`` was published by this :class:`Bus` (its ``auth`` tag checks)."""
        if len(payload) <= _AUTH_SUFFIX_LEN or not payload.endswith(b'"}'):
            return False
        cut = len(payload) - _AUTH_SUFFIX_LEN
        if payload[cut:cut + len(_AUTH_PREFIX)] != _AUTH_PREFIX:
            return False
        body = payload[:cut] + b"}"
        return hmac.compare_digest(self._tag(body), payload[-_AUTH_HEX - 2:-2])

    def _put(self, msg: VehicleStatus | BusEvent | TrajectoryMessage, stream: Stream) -> None:
        pub = self._publisher(msg.vehicle, stream)
        key = (msg.vehicle, stream)
        lock = self._put_locks.get(key)
        if lock is None:
            with self._lock:
                lock = self._put_locks.setdefault(key, threading.Lock())
        with lock:
            payload = self._stamp(msg, stream)
            try:
                pub.put(payload)
            except Exception as exc:
                raise BusError(f"publish {stream} of {msg.vehicle}: "
                               f"{_short_zerror(exc)}") from exc

    def publish_status(self, status: VehicleStatus) -> None:
        """Publish on ``stlfleet/<mission>/<vehicle>/status`` (drop under congestion).

        ``mission``, ``seq``, ``station``, ``session`` and the ``auth`` tag are stamped, and
        ``wall_time`` if it is ``None``; the caller's object is not modified.
        """
        self._put(status, "status")

    def publish_event(self, event: BusEvent) -> None:
        """Publish on ``stlfleet/<mission>/<vehicle>/events`` (reliable, high priority)."""
        self._put(event, "events")

    def publish_plan(self, plan: TrajectoryMessage) -> None:
        """Publish on ``stlfleet/<mission>/<vehicle>/plan`` (reliable)."""
        self._put(plan, "plan")

    def has_subscribers(self, vehicle: str, stream: Stream = "status") -> bool:
        """Whether any subscriber (anywhere on the bus) matches this vehicle's stream."""
        status = self._publisher(vehicle, stream).matching_status
        return bool(getattr(status, "matching", status))

    def wait_for_subscribers(self, vehicles: Iterable[str], stream: Stream = "status",
                             timeout: float = 5.0) -> bool:
        """Block until every vehicle's ``stream`` has a matching subscriber, or ``timeout``."""
        deadline = time.monotonic() + timeout
        pending = list(vehicles)
        while pending:
            pending = [v for v in pending if not self.has_subscribers(v, stream)]
            if not pending:
                break
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    # ------------------------------------------------------------------ subscribing

    def _forget(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subscriptions:
                self._subscriptions.remove(sub)

    def _declare(self, key: str, on_sample: Callable[[Any], None]) -> Subscription:
        with self._lock:
            if self._closed:
                raise BusError("bus is closed")
        subscriber = self.session.declare_subscriber(key, on_sample)
        sub = Subscription(self, subscriber, key)
        with self._lock:
            self._subscriptions.append(sub)
        log.debug("subscribed to %s", key)
        return sub

    def add_reject_listener(self, listener: Callable[[str, str, str], None]) -> None:
        """Call ``listener(key, reason, text)`` the first time a (key, reason) is dropped.

        ``reason`` is one of :data:`DROP_REASONS`; ``text`` one line. Runs on zenoh's thread:
        keep it short (e.g. queue a flight-log event).
        """
        with self._lock:
            self._reject_listeners.append(listener)

    def drop_counts(self) -> dict[str, int]:
        """Messages dropped so far, by reason (a copy of :attr:`dropped`)."""
        with self._lock:
            return dict(self.dropped)

    def _drop(self, key: str, reason: str, text: str) -> None:
        """Count a dropped message; report it once per (key, reason)."""
        with self._lock:
            self.dropped[reason] += 1
            first = (key, reason) not in self._reported and \
                len(self._reported) < MAX_REPORTED_KEYS
            if first:
                self._reported.add((key, reason))
            listeners = list(self._reject_listeners) if first else []
        if not first:
            log.debug("bus: dropping message on %s (%s): %s", key, reason, text)
            return
        log.warning("bus: dropping message on %s (%s): %s%s", key[:120], reason, text,
                    "" if reason in ("session", "station") else
                    " (further drops of this kind on this key are counted, not logged)")
        for listener in listeners:
            try:
                listener(key, reason, text)
            except Exception:
                log.exception("bus: reject listener failed")

    def _read_sample(self, sample: Any, stream: str) -> tuple[str, bytes] | None:
        """``(key, payload bytes)`` if the payload is within the size limit, else drop."""
        key = str(sample.key_expr)
        payload = sample.payload
        limit = MAX_PAYLOAD_BYTES.get(stream, MAX_ANY_PAYLOAD_BYTES)
        size = len(payload)
        if size > limit:  # checked before copying it out of zenoh
            self._drop(key, "size", f"{size} bytes, more than the {limit} allowed")
            return None
        return key, payload.to_bytes()

    def _subscribe_typed(self, stream: Stream, cls: type, callback: Callable[[Any], None],
                         vehicle: str, *, session: str | None = None,
                         station: str | None = None, own: bool = False) -> Subscription:
        key = key_expr(self.mission, vehicle, stream)
        if session is not None:
            validate_name(session, "session id")
        if station is not None:
            validate_name(station, "station")
        last_seq: dict[str, int] = {}  # own: per vehicle, the last seq accepted

        def on_sample(sample: Any) -> None:
            try:
                read = self._read_sample(sample, stream)
                if read is None:
                    return
                k, raw = read
                if own and not self.is_own(raw):
                    self._drop(k, "foreign", "not published by this bus session "
                                             f"({self.session_id})")
                    return
                try:
                    msg = cls.from_json(raw)
                except PayloadRejected as exc:
                    self._drop(k, exc.reason, str(exc))
                    return
                except BusMessageError as exc:
                    self._drop(k, "invalid", str(exc))
                    return
                parts = parse_key(k)
                if parts is None or parts[0] != msg.mission or parts[1] != msg.vehicle:
                    self._drop(k, "key", f"message of {_short(msg.mission)}/"
                                         f"{_short(msg.vehicle)} on another key")
                    return
                if session is not None and msg.session != session:
                    self._drop(k, "session", f"session {msg.session!r} from station "
                                             f"{msg.station!r}, not {session!r}")
                    return
                if station is not None and msg.station != station:
                    self._drop(k, "station", f"station {msg.station!r}, not {station!r}")
                    return
                if own:
                    prev = last_seq.get(msg.vehicle)
                    if prev is not None and msg.seq <= prev:
                        self._drop(k, "replay", f"seq {msg.seq} after {prev}")
                        return
                    last_seq[msg.vehicle] = msg.seq
            except Exception:  # never let a payload raise into zenoh
                log.exception("bus: unexpected error reading %s", stream)
                with self._lock:
                    self.dropped["invalid"] += 1
                return
            try:
                callback(msg)
            except Exception:
                log.exception("bus: %s callback failed on %s", stream, k)

        return self._declare(key, on_sample)

    def subscribe_status(self, callback: Callable[[VehicleStatus], None],
                         vehicle: str = WILDCARD, *, session: str | None = None,
                         station: str | None = None, own: bool = False) -> Subscription:
        """Call ``callback(VehicleStatus)`` for every status of ``vehicle`` (default all).

        Filters: ``session`` / ``station``: only messages stamped with that session id /
        station id (self-declared, so this separates flights, it does not authenticate);
        ``own=True``: only messages this very bus published (``auth`` tag checked, ``seq``
        increasing), which no other process can forge or replay. A monitor acting on its own
        flight's statuses uses ``own=True``.
        """
        return self._subscribe_typed("status", VehicleStatus, callback, vehicle,
                                     session=session, station=station, own=own)

    def subscribe_events(self, callback: Callable[[BusEvent], None],
                         vehicle: str = WILDCARD, *, session: str | None = None,
                         station: str | None = None, own: bool = False) -> Subscription:
        """Call ``callback(BusEvent)`` for every event of ``vehicle`` (filters as for status)."""
        return self._subscribe_typed("events", BusEvent, callback, vehicle,
                                     session=session, station=station, own=own)

    def subscribe_plans(self, callback: Callable[[TrajectoryMessage], None],
                        vehicle: str = WILDCARD, *, session: str | None = None,
                        station: str | None = None, own: bool = False) -> Subscription:
        """Call ``callback(TrajectoryMessage)`` for every new plan of ``vehicle``."""
        return self._subscribe_typed("plan", TrajectoryMessage, callback, vehicle,
                                     session=session, station=station, own=own)

    def subscribe_raw(self, callback: Callable[[str, str], None],
                      streams: Sequence[str] = STREAMS,
                      vehicle: str = WILDCARD) -> list[Subscription]:
        """Call ``callback(key, payload_text)`` with the undecoded messages of ``streams``.

        Payloads still pass the size, UTF-8 and depth checks (others are dropped and counted);
        they are not decoded, so filters do not apply.
        """
        subs = []
        for stream in streams:
            def on_sample(sample: Any, stream: str = stream) -> None:
                try:
                    read = self._read_sample(sample, stream)
                    if read is None:
                        return
                    k, raw = read
                    text = check_payload(raw, max_bytes=MAX_PAYLOAD_BYTES[stream])
                except PayloadRejected as exc:
                    self._drop(str(sample.key_expr), exc.reason, str(exc))
                    return
                except Exception:
                    log.exception("bus: unexpected error reading raw %s", stream)
                    return
                try:
                    callback(k, text)
                except Exception:
                    log.exception("bus: raw callback failed on %s", k)

            subs.append(self._declare(key_expr(self.mission, vehicle, stream), on_sample))
        return subs

    def status_cache(self, window_s: float = 2.0, *, session: str | None = None,
                     station: str | None = None, own: bool = False) -> StatusCache:
        """A :class:`StatusCache` fed by a status subscription that lives as long as the bus
        (filters as in :meth:`subscribe_status`)."""
        cache = StatusCache(window_s)
        self.subscribe_status(cache.update, session=session, station=station, own=own)
        return cache

    def event_log(self, maxlen: int = 100, *, session: str | None = None,
                  station: str | None = None, own: bool = False) -> EventLog:
        """An :class:`EventLog` fed by an events subscription that lives as long as the bus."""
        events = EventLog(maxlen)
        self.subscribe_events(events.append, session=session, station=station, own=own)
        return events

    def plan_cache(self, *, session: str | None = None, station: str | None = None,
                   own: bool = False) -> PlanCache:
        """A :class:`PlanCache` fed by a plan subscription that lives as long as the bus."""
        plans = PlanCache()
        self.subscribe_plans(plans.update, session=session, station=station, own=own)
        return plans


# --------------------------------------------------------------------------- producers


def _num(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def status_from_state(
    state: Any,
    *,
    t_mission: float | None,
    progress: Progress | None = None,
    plan_version: int = 0,
    wall_time: float | None = None,
) -> VehicleStatus:
    """A :class:`VehicleStatus` from a :class:`vehicles.state.VehicleState` (duck-typed).

    Converts the vehicle layer's units to the bus's: battery 0..1 -> %, link loss fraction ->
    %, TIMESYNC round trip ms -> s, infinite heartbeat age -> ``None``; an unknown position or
    velocity (frame origin not yet known) becomes ``[null, null, null]``.
    """
    nan3 = (math.nan, math.nan, math.nan)

    def vec(v: Any) -> tuple[float, float, float]:
        if v is None:
            return nan3
        x, y, z = (float(c) for c in v)
        return (x, y, z)

    remaining = _num(getattr(state, "battery_remaining", None))
    link = getattr(state, "link", None)
    if link is not None:
        loss = _num(getattr(link, "loss", None))
        latency_ms = _num(getattr(link, "latency_ms", None))
        bus_link = LinkHealth(
            heartbeat_age_s=_num(getattr(link, "heartbeat_age", None)),
            loss_pct=None if loss is None else 100.0 * loss,
            latency_s=None if latency_ms is None else latency_ms / 1000.0,
            connected=getattr(link, "connected", None),
        )
    else:
        bus_link = LinkHealth()
    attitude = getattr(state, "attitude", None)
    landed = getattr(state, "landed", None)
    return VehicleStatus(
        vehicle=state.vehicle_id,
        t_mission=t_mission,
        position=vec(getattr(state, "position", None)),
        velocity=vec(getattr(state, "velocity", None)),
        mode=str(getattr(state, "mode", "") or ""),
        armed=bool(getattr(state, "armed", False)),
        yaw=_num(getattr(attitude, "yaw", None)) if attitude is not None else None,
        battery=Battery(
            voltage_v=_num(getattr(state, "battery_voltage", None)),
            remaining_pct=None if remaining is None else 100.0 * remaining,
        ),
        link=bus_link,
        progress=progress or Progress(),
        plan_version=int(plan_version),
        landed=getattr(landed, "name", None if landed is None else str(landed)),
        wall_time=wall_time,
    )


def status_contradicts(
    status: VehicleStatus,
    state: Any,
    *,
    tolerance_m: float = 1.0,
    dt_s: float = 0.0,
    check_mode: bool = False,
) -> str | None:
    """Why a bus ``status`` cannot describe ``state`` (this station's own MAVLink telemetry of
    the vehicle, a :class:`vehicles.state.VehicleState`, duck-typed), or ``None``.

    Checked, where both sides know the value: the vehicle id; ``armed``; the landed state
    (``ON_GROUND`` vs ``IN_AIR`` only: the transitions are legitimately racy); the position:
    ``|p_bus - p_link| > tolerance_m + v_max·|dt_s|`` with ``v_max`` the larger of the two
    speeds and ``dt_s`` the difference of their sample times [s]; with ``check_mode`` the
    flight mode name. A monitor logs and ignores a status for which this returns a reason.
    """
    vid = getattr(state, "vehicle_id", None)
    if vid is not None and vid != status.vehicle:
        return f"vehicle: bus {status.vehicle!r}, link {vid!r}"
    armed = getattr(state, "armed", None)
    if isinstance(armed, bool) and armed != status.armed:
        return f"armed: bus {status.armed}, link {armed}"
    landed = getattr(state, "landed", None)
    landed = getattr(landed, "name", None if landed is None else str(landed))
    firm = ("ON_GROUND", "IN_AIR")
    if landed in firm and status.landed in firm and landed != status.landed:
        return f"landed: bus {status.landed}, link {landed}"
    if check_mode:
        mode = getattr(state, "mode", None)
        if mode and status.mode and str(mode) != status.mode:
            return f"mode: bus {status.mode}, link {mode}"
    p_link = getattr(state, "position", None)
    if p_link is not None:
        try:
            pl = [float(c) for c in p_link]
        except (TypeError, ValueError):
            pl = []
        pb = list(status.position)
        if len(pl) == 3 and all(map(math.isfinite, pl + pb)):
            v_link = getattr(state, "velocity", None)
            speeds = [status.speed] if math.isfinite(status.speed) else []
            if v_link is not None:
                try:
                    s_link = math.sqrt(sum(float(c) ** 2 for c in v_link))
                    if math.isfinite(s_link):
                        speeds.append(s_link)
                except (TypeError, ValueError):
                    pass
            allowed = tolerance_m + (max(speeds) if speeds else 0.0) * abs(dt_s)
            err = math.dist(pb, pl)
            if err > allowed:
                return f"position: bus {err:.2f} m from the link (allowed {allowed:.2f} m)"
    return None
