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

import hashlib
import hmac
import json
import logging
import secrets
import threading
import time
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

from executor.bus.caches import (  # noqa: F401
    CachedStatus,
    EventLog,
    PlanCache,
    ReceivedEvent,
    StatusCache,
)
from executor.bus.messages import (
    MAX_PAYLOAD_BYTES,
    BusEvent,
    TrajectoryMessage,
    VehicleStatus,
)
from executor.bus.names import (  # noqa: F401 - the names other rooms import from here
    DEFAULT_ENDPOINT,
    DEFAULT_PORT,
    DEFAULT_TLS_ENDPOINT,
    EPHEMERAL_LOOPBACK,
    EPHEMERAL_TLS_LOOPBACK,
    KEY_ROOT,
    MAX_CACHE_ENTRIES,
    MAX_REPORTED_KEYS,
    STATUS_QUEUE_BATCHES,
    STREAMS,
    WILDCARD,
    ZENOH_MAX_MESSAGE_BYTES,
    BusError,
    Mode,
    Stream,
    _short,
    _short_zerror,
    check_endpoints,
    default_endpoint,
    default_station_id,
    endpoint_port,
    is_loopback_endpoint,
    key_expr,
    new_session_id,
    open_session,
    parse_key,
    validate_endpoint,
    validate_name,
    zenoh_config,
    zenoh_config_dict,
)
from executor.bus.producers import status_contradicts, status_from_state  # noqa: F401
from executor.bus.subscribe import DROP_REASONS, Receiver, Subscription  # noqa: F401

if TYPE_CHECKING:
    import zenoh

    from executor.bus.auth import BusSecurity


log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- the bus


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

class Bus(Receiver):
    """A Zenoh session speaking the stlfleet bus protocol for one mission.

    Publishing uses one declared publisher per (vehicle, stream), created on first use. Every
    published message is stamped with ``mission``, ``seq``, ``station`` (this ground station's
    id), ``session`` (this flight's session id) and an ``auth`` tag: HMAC-SHA256 under a
    random key held only by this object, over the message text before the tag.

    Subscriptions check each payload's size before copying it out of zenoh, its UTF-8 and
    nesting depth before decoding it, then decode, filter and hand it to the callback on
    zenoh's threads. Refused payloads are dropped, counted in :attr:`dropped` (by reason, see
    :data:`DROP_REASONS`) and reported once per (key, reason) — other ground stations'
    messages once per reason — with a log line and the reject listeners
    (:meth:`add_reject_listener`); :meth:`close` logs the count of those. Callback
    exceptions are logged and never reach zenoh. A bus opened on mission ``"*"`` listens to
    every mission and cannot publish.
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
        self._init_receiver()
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
        summary = self.drop_summary()
        if summary:
            log.warning("%s", summary)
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
