"""Bus names and endpoints: key expressions, session and station ids, the Zenoh configuration
(loopback, multicast scouting off, explicit endpoints only) and opening a session."""

from __future__ import annotations

import json
import logging
import re
import secrets
import socket
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any, Literal

from executor.bus.messages import MAX_ANY_PAYLOAD_BYTES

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
# the key chunk of fleet-wide events (stlfleet/<mission>/fleet.all/events): vehicle ids have no
# "." (planning.mission.VEHICLE_ID_PATTERN), so this is never a vehicle's
FLEET = "fleet.all"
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
