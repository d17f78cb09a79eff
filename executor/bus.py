"""The stlfleet status bus on Eclipse Zenoh (issue #6; message format in ``docs/bus.md``).

Every vehicle's state goes out at >= 5 Hz on ``stlfleet/<mission>/<vehicle>/status``, its events on
``.../events`` and each new trajectory on ``.../plan`` (:mod:`executor.bus_messages`). The monitor,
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
"""

from __future__ import annotations

import collections
import json
import logging
import math
import re
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from executor.bus_messages import (
    Battery,
    BusEvent,
    BusMessageError,
    LinkHealth,
    Progress,
    TrajectoryMessage,
    VehicleStatus,
)

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)

KEY_ROOT = "stlfleet"
STREAMS = ("status", "events", "plan")
Stream = Literal["status", "events", "plan"]
Mode = Literal["peer", "client", "router"]
DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"
WILDCARD = "*"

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


def zenoh_config_dict(
    mode: Mode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    gossip: bool = True,
) -> dict[str, Any]:
    """The stlfleet Zenoh configuration as a plain dict (JSON5-compatible).

    Multicast scouting is off and only the given endpoints are used, so nothing but what the
    caller names is ever bound or dialled. Gossip lets peers that share a node find each other.
    A failed ``connect`` does not abort a peer or router: it keeps retrying in the background.
    """
    for ep in (*listen, *connect):
        validate_endpoint(ep)
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"mode {mode!r}: expected peer, client or router")
    return {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect), "exit_on_failure": mode == "client"},
        "scouting": {
            "multicast": {"enabled": False},
            "gossip": {"enabled": bool(gossip) and mode != "client", "multihop": False},
        },
        "transport": {"shared_memory": {"enabled": False}},
        "adminspace": {"enabled": False},
    }


def zenoh_config(
    mode: Mode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    gossip: bool = True,
) -> zenoh.Config:
    """:func:`zenoh_config_dict` as a :class:`zenoh.Config` (via ``Config.from_json5``)."""
    import zenoh

    return zenoh.Config.from_json5(
        json.dumps(zenoh_config_dict(mode, listen, connect, gossip=gossip))
    )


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
) -> zenoh.Session:
    """Open a Zenoh session with :func:`zenoh_config`; failures raise :class:`BusError`."""
    import zenoh

    config = zenoh_config(mode, listen, connect, gossip=gossip)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise BusError(f"cannot open zenoh {mode} (listen {list(listen)}, connect "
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
    """Latest :class:`VehicleStatus` per (mission, vehicle), fed by a bus subscription.

    Thread-safe: zenoh calls :meth:`update` from its own threads while the monitor reads.
    The rate estimate over the last ``window_s`` seconds is
    ``(n - 1) / max(t_now - t_first, t_last - t_first)`` for the ``n`` arrivals in the window,
    so it decays to 0 when a vehicle goes silent.
    """

    def __init__(self, window_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        if window_s <= 0:
            raise ValueError("window_s must be positive")
        self.window_s = float(window_s)
        self._clock = clock
        self._wall = wall_clock
        self._lock = threading.Lock()
        self._entries: dict[tuple[str, str], _Entry] = {}

    def update(self, status: VehicleStatus, *, received_mono: float | None = None,
               received_wall: float | None = None) -> None:
        """Record a received status (the subscription callback)."""
        mono = self._clock() if received_mono is None else received_mono
        wall = self._wall() if received_wall is None else received_wall
        key = (status.mission, status.vehicle)
        with self._lock:
            e = self._entries.get(key)
            if e is None:
                e = self._entries[key] = _Entry()
            prev = e.status
            if prev is not None:
                gap = status.seq - prev.seq
                if gap > 1:
                    e.missed += gap - 1
                elif gap <= 0:  # publisher restarted: a new sequence
                    log.debug("status %s/%s: seq %d after %d, publisher restarted",
                              *key, status.seq, prev.seq)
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

    def get(self, vehicle: str, mission: str | None = None) -> CachedStatus | None:
        """Latest status of ``vehicle`` (in ``mission``, or the most recent of any mission)."""
        now = self._clock()
        with self._lock:
            found = [e for (m, v), e in self._entries.items()
                     if v == vehicle and (mission is None or m == mission)]
            if not found:
                return None
            return self._cached(max(found, key=lambda e: e.received_mono), now)

    def snapshot(self) -> list[CachedStatus]:
        """All vehicles' latest statuses, sorted by (mission, vehicle)."""
        now = self._clock()
        with self._lock:
            return [self._cached(self._entries[k], now) for k in sorted(self._entries)]

    def vehicles(self) -> list[str]:
        """Vehicle names seen so far (sorted, de-duplicated across missions)."""
        with self._lock:
            return sorted({v for _, v in self._entries})

    def rate(self, vehicle: str, mission: str | None = None) -> float:
        """Arrival rate [Hz] of ``vehicle``'s status over the window (0 if unknown)."""
        c = self.get(vehicle, mission)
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
    """Latest :class:`TrajectoryMessage` per (mission, vehicle), highest ``plan_version`` wins."""

    def __init__(self) -> None:
        self._plans: dict[tuple[str, str], TrajectoryMessage] = {}
        self._lock = threading.Lock()

    def update(self, plan: TrajectoryMessage) -> None:
        key = (plan.mission, plan.vehicle)
        with self._lock:
            old = self._plans.get(key)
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


class Bus:
    """A Zenoh session speaking the stlfleet bus protocol for one mission.

    Publishing uses one declared publisher per (vehicle, stream), created on first use.
    Subscriptions decode messages and hand them to callbacks on zenoh's threads; bad payloads
    are logged and dropped, callback exceptions are logged and never reach zenoh. A bus opened
    on mission ``"*"`` listens to every mission and cannot publish.
    """

    def __init__(self, session: zenoh.Session, mission: str, *, mode: Mode = "peer",
                 listen: Sequence[str] = (), connect: Sequence[str] = (),
                 owns_session: bool = True) -> None:
        self.session = session
        self.mission = validate_name(mission, "mission", wildcard=True)
        self.mode = mode
        self.listen = list(listen)
        self.connect = list(connect)
        self._owns_session = owns_session
        self._lock = threading.Lock()
        self._publishers: dict[tuple[str, str], Any] = {}
        self._seq: dict[tuple[str, str], int] = {}
        self._subscriptions: list[Subscription] = []
        self._warned_keys: set[str] = set()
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
        rendezvous: str = DEFAULT_ENDPOINT,
    ) -> Bus:
        """Open the bus for ``mission_name`` (``"*"``: watch all missions, no publishing).

        - ``listen=None, connect=None`` (peer): listen on ``rendezvous`` (loopback 7447); if
          another process already holds it, listen on an ephemeral loopback port and connect
          to it instead. Everything on one machine then meshes with no configuration.
        - otherwise: exactly the given endpoints; ``listen=None`` means an ephemeral loopback
          port for peers (so gossip can mesh local peers) and nothing for clients.

        ``mode="client"`` needs ``connect`` and fails at once if it is unreachable; peers
        retry unreachable ``connect`` endpoints in the background.
        """
        validate_name(mission_name, "mission", wildcard=True)
        if mode == "client" and not connect:
            raise ValueError("mode 'client' needs at least one connect endpoint")
        if connect is None and listen is None and mode == "peer":
            validate_endpoint(rendezvous)
            try:
                session = open_session("peer", [rendezvous], [], gossip=gossip)
                listen_eps, connect_eps = [rendezvous], []
                log.info("bus: hosting the rendezvous on %s", rendezvous)
            except BusError as exc:
                log.info("bus: rendezvous %s is taken (%s); joining it", rendezvous, exc)
                listen_eps, connect_eps = [EPHEMERAL_LOOPBACK], [rendezvous]
                session = open_session("peer", listen_eps, connect_eps, gossip=gossip)
        else:
            connect_eps = list(connect or [])
            if listen is None:
                listen_eps = [] if mode == "client" else (
                    [DEFAULT_ENDPOINT] if mode == "router" else [EPHEMERAL_LOOPBACK])
            else:
                listen_eps = list(listen)
            for ep in (*listen_eps, *connect_eps):
                validate_endpoint(ep)
            session = open_session(mode, listen_eps, connect_eps, gossip=gossip)
        bus = cls(session, mission_name, mode=mode, listen=listen_eps, connect=connect_eps)
        log.info("bus %s open: mission %s, mode %s, listen %s, connect %s",
                 bus.zid, mission_name, mode, listen_eps, connect_eps)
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

    def info(self) -> dict[str, Any]:
        """Session id, mode, endpoints and the peers/routers currently connected."""
        i = self.session.info
        return {
            "zid": self.zid,
            "mode": self.mode,
            "listen": list(self.listen),
            "connect": list(self.connect),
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

    def _stamp(self, msg: VehicleStatus | BusEvent | TrajectoryMessage, stream: Stream) -> str:
        if msg.mission and msg.mission != self.mission:
            raise ValueError(f"message for mission {msg.mission!r} on the bus of "
                             f"{self.mission!r}")
        data = msg.to_dict()
        data["mission"] = self.mission
        with self._lock:
            seq = self._seq.get((msg.vehicle, stream), 0)
            self._seq[(msg.vehicle, stream)] = seq + 1
        data["seq"] = seq
        if data.get("wall_time") is None:
            data["wall_time"] = time.time()
        return json.dumps(data, separators=(",", ":"), allow_nan=False)

    def _put(self, msg: VehicleStatus | BusEvent | TrajectoryMessage, stream: Stream) -> None:
        pub = self._publisher(msg.vehicle, stream)
        payload = self._stamp(msg, stream)
        try:
            pub.put(payload)
        except Exception as exc:
            raise BusError(f"publish {stream} of {msg.vehicle}: {_short_zerror(exc)}") from exc

    def publish_status(self, status: VehicleStatus) -> None:
        """Publish on ``stlfleet/<mission>/<vehicle>/status`` (drop under congestion).

        ``mission`` and ``seq`` are stamped, and ``wall_time`` if it is ``None``; the
        caller's object is not modified.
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

    def _bad_payload(self, key: str, exc: Exception) -> None:
        level = logging.DEBUG if key in self._warned_keys else logging.WARNING
        self._warned_keys.add(key)
        log.log(level, "bus: dropping bad message on %s: %s", key, exc)

    def _subscribe_typed(self, stream: Stream, cls: type, callback: Callable[[Any], None],
                         vehicle: str) -> Subscription:
        key = key_expr(self.mission, vehicle, stream)

        def on_sample(sample: Any) -> None:
            k = str(sample.key_expr)
            try:
                msg = cls.from_json(sample.payload.to_bytes())
            except BusMessageError as exc:
                self._bad_payload(k, exc)
                return
            try:
                callback(msg)
            except Exception:
                log.exception("bus: %s callback failed on %s", stream, k)

        return self._declare(key, on_sample)

    def subscribe_status(self, callback: Callable[[VehicleStatus], None],
                         vehicle: str = WILDCARD) -> Subscription:
        """Call ``callback(VehicleStatus)`` for every status of ``vehicle`` (default all)."""
        return self._subscribe_typed("status", VehicleStatus, callback, vehicle)

    def subscribe_events(self, callback: Callable[[BusEvent], None],
                         vehicle: str = WILDCARD) -> Subscription:
        """Call ``callback(BusEvent)`` for every event of ``vehicle`` (default all)."""
        return self._subscribe_typed("events", BusEvent, callback, vehicle)

    def subscribe_plans(self, callback: Callable[[TrajectoryMessage], None],
                        vehicle: str = WILDCARD) -> Subscription:
        """Call ``callback(TrajectoryMessage)`` for every new plan of ``vehicle``."""
        return self._subscribe_typed("plan", TrajectoryMessage, callback, vehicle)

    def subscribe_raw(self, callback: Callable[[str, str], None],
                      streams: Sequence[str] = STREAMS,
                      vehicle: str = WILDCARD) -> list[Subscription]:
        """Call ``callback(key, payload_text)`` with the undecoded messages of ``streams``."""
        subs = []
        for stream in streams:
            def on_sample(sample: Any) -> None:
                try:
                    callback(str(sample.key_expr), sample.payload.to_string())
                except Exception:
                    log.exception("bus: raw callback failed on %s", sample.key_expr)

            subs.append(self._declare(key_expr(self.mission, vehicle, stream), on_sample))
        return subs

    def status_cache(self, window_s: float = 2.0) -> StatusCache:
        """A :class:`StatusCache` fed by a status subscription that lives as long as the bus."""
        cache = StatusCache(window_s)
        self.subscribe_status(cache.update)
        return cache

    def event_log(self, maxlen: int = 100) -> EventLog:
        """An :class:`EventLog` fed by an events subscription that lives as long as the bus."""
        events = EventLog(maxlen)
        self.subscribe_events(events.append)
        return events

    def plan_cache(self) -> PlanCache:
        """A :class:`PlanCache` fed by a plan subscription that lives as long as the bus."""
        plans = PlanCache()
        self.subscribe_plans(plans.update)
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
