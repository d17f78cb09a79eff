"""One MAVLink 2 connection per vehicle (the IO layer; no autopilot knowledge here).

The rooms, in the order a frame passes them (as skybrush-server splits its MAVLink extension):

* :mod:`.addresses` — vehicle URLs (:func:`parse_url`, :class:`LinkAddress`, :class:`LinkError`);
* :mod:`.transports` — a UDP socket, a TCP connection or a serial port, non-blocking;
* :mod:`.hub` — :class:`LinkHub`, one receiver thread (a selector) for every link, and timers;
* :mod:`.receive` — the frame filter: pinned address, system id, signing, then decode;
* :mod:`.connection` — :class:`MavLink`, one vehicle's link (send, listen, wait), and
  :class:`Subscription`;
* :mod:`.health` — what a link reports: :class:`LinkEvent`, :class:`SigningObservation`,
  :class:`LinkHealth`;
* :mod:`.dialects` — the pymavlink dialects (``mavlink`` is ``common``) and the GCS's ids.

:func:`parse_url` and :meth:`MavLink.open` raise nothing but :class:`LinkError` (one line).
"""

from __future__ import annotations

from vehicles.link.addresses import LinkAddress, LinkError, format_address, parse_url
from vehicles.link.connection import Listener, MavLink, RawListener, Subscription
from vehicles.link.dialects import (
    AUTOPILOT_COMPID,
    GCS_COMPID,
    GCS_SYSID,
    dialect_module,
    mavlink,
)
from vehicles.link.health import LinkEvent, LinkHealth, SigningObservation
from vehicles.link.hub import LinkHub, SystemClock, realtime_thread
from vehicles.link.transports import open_transport

__all__ = ["AUTOPILOT_COMPID", "GCS_COMPID", "GCS_SYSID", "LinkAddress", "LinkError",
           "LinkEvent", "LinkHealth", "LinkHub", "Listener", "MavLink", "RawListener",
           "SigningObservation", "Subscription", "SystemClock", "dialect_module",
           "format_address", "mavlink", "open_transport", "parse_url", "realtime_thread"]
