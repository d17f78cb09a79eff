"""Vehicle URLs: :func:`parse_url` turns ``udpin://HOST:PORT`` & co. into a :class:`LinkAddress`.

URLs (the mission file's ``vehicles[i].url``, or ``--connect ID=URL``)::

    udpin://HOST:PORT     listen on HOST:PORT; reply to the vehicle's address (PX4 SITL's GCS side)
    udpout://HOST:PORT    send to HOST:PORT (and receive the replies on the same socket)
    udp://HOST:PORT       same as udpin (MAVSDK spelling)
    tcp://HOST:PORT       connect to a TCP server (ArduPilot SITL's 5760)
    tcpin://HOST:PORT     accept one TCP client
    serial:///dev/ttyUSB0:57600   (or ?baud=57600)   a serial radio (needs pyserial)

:func:`parse_url` raises nothing but :class:`LinkError` (one line).
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlsplit


class LinkError(ValueError):
    """A URL that cannot be used, or a port that cannot be opened; one line."""



@dataclass(frozen=True)
class LinkAddress:
    """A parsed vehicle URL."""

    scheme: str  # udpin | udpout | tcp | tcpin | serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp",
            "tcpin": "tcpin", "serial": "serial"}
_DOTTED = re.compile(r"[0-9.]+")
_HOSTNAME = re.compile(r"(?=.{1,253}$)[A-Za-z0-9_]([A-Za-z0-9_-]{0,62})"
                       r"(\.[A-Za-z0-9_]([A-Za-z0-9_-]{0,62}))*\.?")


def parse_url(url: str) -> LinkAddress:
    """Parse a vehicle URL. Raises only :class:`LinkError`, whose text is one line naming the
    URL and what is wrong (scheme, IPv6 brackets, IPv4 address, port, baud rate)."""
    text = _show(url)
    if not isinstance(url, str):
        raise LinkError(f"{text}: a vehicle URL is text like udpin://127.0.0.1:14540")
    try:
        return _parse_url(url, text)
    except LinkError:
        raise
    except Exception as exc:  # noqa: BLE001 - the contract: nothing but LinkError escapes
        raise LinkError(f"{text}: not a vehicle URL ({_one_line(exc)})") from None


def _parse_url(url: str, text: str) -> LinkAddress:
    if any(c in url for c in "\x00\r\n\t "):
        raise LinkError(f"{text}: a URL cannot contain spaces or control characters")
    if "://" not in url:
        raise LinkError(f"{text}: not a URL; write e.g. udpin://127.0.0.1:14540")
    try:
        parts = urlsplit(url)
    except ValueError as exc:  # "Invalid IPv6 URL" for a missing bracket
        raise LinkError(f"{text}: {_one_line(exc)} (write IPv6 as udpin://[::1]:14540)"
                        ) from None
    scheme = _SCHEMES.get(parts.scheme.lower())
    if scheme is None:
        raise LinkError(f"{text}: unknown scheme {parts.scheme!r}; use one of "
                        f"{', '.join(sorted(_SCHEMES))}")
    if scheme == "serial":
        return _parse_serial(parts, text)
    try:
        port = parts.port
    except ValueError:
        raise LinkError(f"{text}: port is not a number in 1..65535") from None
    if port is None:
        raise LinkError(f"{text}: no port (write {scheme}://HOST:PORT)")
    if port == 0 and scheme in ("udpout", "tcp"):
        raise LinkError(f"{text}: port 0 cannot be connected to")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise LinkError(f"{text}: unexpected path or query after HOST:PORT")
    host = parts.hostname or ("0.0.0.0" if scheme in ("udpin", "tcpin") else "127.0.0.1")
    _check_host(host, text)
    return LinkAddress(scheme, host=host, port=port)


def _check_host(host: str, text: str) -> None:
    if ":" in host:
        try:
            ipaddress.IPv6Address(host.split("%", 1)[0])
        except ValueError:
            raise LinkError(f"{text}: {host!r} is not an IPv6 address") from None
        return
    if _DOTTED.fullmatch(host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise LinkError(f"{text}: {host!r} is not an IPv4 address") from None
        return
    if not _HOSTNAME.fullmatch(host):
        raise LinkError(f"{text}: {host!r} is not a host name")


def _parse_serial(parts: Any, text: str) -> LinkAddress:
    path = parts.path or parts.netloc
    query = parse_qs(parts.query)
    baud = 57600
    if "baud" in query:
        baud_text = query["baud"][0]
    elif ":" in path:
        path, baud_text = path.rsplit(":", 1)
    else:
        baud_text = str(baud)
    try:
        baud = int(baud_text)
    except ValueError:
        raise LinkError(f"{text}: baud rate {baud_text!r} is not a number") from None
    if not 50 <= baud <= 20_000_000:
        raise LinkError(f"{text}: baud rate {baud} is out of range")
    if not path:
        raise LinkError(f"{text}: no serial device")
    return LinkAddress("serial", device=path, baud=baud)


def _one_line(x: object) -> str:
    """``str(x)`` on one line, at most 120 characters."""
    text = " ".join(str(x).split())
    return text if len(text) <= 120 else text[:117] + "..."


def _show(url: object) -> str:
    """A URL as it appears in messages: quoted, one line, at most 120 characters."""
    return repr(_one_line(url)) if isinstance(url, str) else _one_line(repr(url))


def format_address(addr: Any) -> str:
    """``host:port`` of a socket address (``[v6]:port``), or ``str(addr)``."""
    if isinstance(addr, tuple) and len(addr) >= 2:
        host = str(addr[0])
        return f"[{host}]:{addr[1]}" if ":" in host else f"{host}:{addr[1]}"
    return "" if addr is None else str(addr)
