"""Connecting: every vehicle's link opened, its heartbeat, telemetry rates and local origin;
the links' signing keys (contract K1 files)."""

from __future__ import annotations

import socket
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from executor.flight.events import FlightAborted
from executor.flight.waits import parallel, wait
from planning.mission import Mission
from vehicles.link import LinkError
from vehicles.signing import SigningConfig
from vehicles.state import PREARM_SETTLE

#: clock s the connection waits, at most, for a pre-arm verdict that counts: the settle time
#: and two SYS_STATUS periods (2 Hz)
PREARM_WAIT = PREARM_SETTLE + 1.0

if TYPE_CHECKING:
    from executor.flight.flight import Flight


def open_links(f: Flight) -> None:
    """Open every vehicle's port now; raises :class:`LinkError` (one line naming the
    vehicle and URL) for a port in use, an unresolvable host, a missing serial driver."""
    for vid, drv in f.drivers.items():
        if drv.link.mav is not None:
            continue
        resolve(vid, drv.link.url, drv.link.address)
        try:
            drv.open()
        except LinkError as exc:
            raise LinkError(f"{vid}: {exc}") from None
    if f.gcs is not None and not f.gcs_open:
        try:
            f.gcs.open()
        except LinkError as exc:
            raise LinkError(f"--gcs: {exc}") from None
        f.gcs_open = True


def connect(f: Flight) -> None:
    """Open every link; heartbeat, telemetry rates and local origin from each vehicle."""
    f.phase = "connect"
    open_links(f)
    f._event("connect", "connecting to " + ", ".join(
        f"{vid} ({d.link.url})" for vid, d in f.drivers.items()))
    timeout = f.options.connect_timeout

    def one(vid: str) -> None:
        drv = f.drivers[vid]
        try:
            drv.connect(timeout, f.ts)
            if f.gcs is not None:
                f.gcs.attach(vid, drv.link)  # the GCS sees it from now on
            if not drv.wait_origin(timeout):
                raise LinkError(f"{vid}: no GPS_GLOBAL_ORIGIN or HOME_POSITION within "
                                f"{timeout:.0f} s (no position estimate?)")
        except Exception:
            if f.closed:  # abandoned after an interrupt: the link is gone
                return
            raise

    results = parallel(f, one, f.drivers, abandon_on_interrupt=True)
    problems = [str(r) for r in results.values() if isinstance(r, Exception)]
    if problems:
        raise FlightAborted("; ".join(problems))
    # wait for a valid position of everybody (telemetry is streaming now)
    try:
        wait(f, lambda: all(d.state().position_valid(f.clock.now())
                            for d in f.drivers.values()),
             timeout, "a valid position from every vehicle")
    except FlightAborted:
        pass  # preflight names the vehicles
    # an autopilot that says it cannot arm in a report from before its verdict counts: wait
    # for one that counts, so that the preflight decides on it however long the steps before
    # took (a loaded machine) rather than letting the arming find it
    try:
        wait(f, lambda: not any(d.autopilot.prearm_awaited(d.state())
                                for d in f.drivers.values()),
             PREARM_WAIT, "a pre-arm verdict from every vehicle")
    except FlightAborted:
        pass  # preflight says what the autopilot reports
    # wait for the heartbeat that says landed / in air
    deadline = f.clock.now() + 0.3
    while f.clock.now() < deadline:
        f.interrupts.check()
        f.clock.poll()


def signing_configs(mission: Mission, fleet_key: str | Path | None = None,
                    per_vehicle: Mapping[str, str | Path] | None = None
                    ) -> dict[str, SigningConfig | None]:
    """Each vehicle's MAVLink 2 signing key (contract K1 files): ``per_vehicle[id]``
    (``--signing-key ID=FILE``), else the mission vehicle's ``signing_key``, else
    ``fleet_key`` (``--signing-key FILE``), else none (unsigned, pinned by address). Raises
    :class:`vehicles.signing.KeyFileError` (one line naming the file) for a bad key file; each
    file is read once."""
    per_vehicle = per_vehicle or {}
    read: dict[str, SigningConfig] = {}
    out: dict[str, SigningConfig | None] = {}
    for v in mission.vehicles:
        path = per_vehicle.get(v.id) or getattr(v, "signing_key", None) or fleet_key
        if path is None:
            out[v.id] = None
            continue
        key = str(path)
        if key not in read:
            read[key] = SigningConfig.from_file(key)
        out[v.id] = read[key]
    return out


def resolve(vid: str, url: str, address: Any) -> None:
    """A ``udpout``/``tcp`` host must resolve now: mavutil defers that to the first send, where
    an unresolvable host only looks like a silent vehicle."""
    if address.scheme not in ("udpout", "tcp"):
        return
    kind = socket.SOCK_DGRAM if address.scheme == "udpout" else socket.SOCK_STREAM
    try:
        socket.getaddrinfo(address.host, address.port, socket.AF_INET, kind)
    except (OSError, UnicodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise LinkError(f"{vid}: {url!r}: cannot open (host {address.host!r}: {why})") from None
