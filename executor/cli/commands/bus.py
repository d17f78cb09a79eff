"""``executor bus``: run a Zenoh router for the status bus.

For fleets whose vehicles and ground stations sit on different machines: start it on one
machine, then point ``executor fly --bus`` and ``executor watch --bus`` at it. No ``zenohd`` is
packaged, so this is a Python zenoh session in ``router`` mode. It listens on loopback only
unless told otherwise, and runs until Ctrl-C or SIGTERM.

With ``--bus-credentials DIR`` (``executor keys bus DIR``) it runs the authenticated bus: TLS
only, every node must present a certificate of the fleet's CA, and its access-control list lets
only station certificates publish (the router itself needs a station certificate: the nodes
accept what it forwards because of it).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from typing import Any

NAME = "bus"
HELP = "Run a Zenoh router for the status bus (vehicles and ground stations on several machines)."

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from executor.bus.auth import add_bus_security_arguments

    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", default=None,
        help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447, or "
             "tls/127.0.0.1:7447 with --bus-credentials; use e.g. tls/0.0.0.0:7447 to "
             "accept other machines)",
    )
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT", default=None,
        help="another router to connect to, repeatable",
    )
    add_bus_security_arguments(parser, default_name="station")


def run(args: argparse.Namespace) -> int:
    """Run the router until Ctrl-C. One function, read top to bottom as the command runs:
    every option checked (one line, exit 2) before the router opens, then the wait."""
    from executor.bus.auth import bus_security_from_args
    from executor.bus.bus import (
        BusError,
        check_endpoints,
        default_endpoint,
        endpoint_port,
        is_loopback_endpoint,
        open_session,
    )
    from executor.cli.options import EXIT_BAD_INPUT, InputError

    try:
        security = bus_security_from_args(args, default_name="station")
    except InputError as exc:
        print(f"executor bus: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if security is not None and not security.is_station:
        print(f"executor bus: --bus-name {security.name}: the router needs a station "
              f"certificate ({', '.join(security.stations)}): nodes refuse what a client "
              "forwards", file=sys.stderr)
        return EXIT_BAD_INPUT
    listen = args.listen or [default_endpoint(security)]
    connect = args.connect or []
    try:
        check_endpoints((*listen, *connect), security)
    except ValueError as exc:
        print(f"executor bus: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for ep in listen:
        if endpoint_port(ep) == 0:
            print(f"executor bus: --listen {ep}: give an explicit port so others can connect",
                  file=sys.stderr)
            return EXIT_BAD_INPUT
        if not is_loopback_endpoint(ep):
            if security is None:
                log.warning("listening on non-loopback %s WITHOUT authentication: anyone who "
                            "reaches it can publish statuses (use --bus-credentials)", ep)
            else:
                log.warning("listening on non-loopback %s: reachable from the network", ep)

    try:
        session = open_session("router", listen, connect, security=security)
    except BusError as exc:
        print(f"executor bus: {exc}", file=sys.stderr)
        return 1

    # the signals received: appending is safe in a handler; setting an Event is not (the
    # handler may run inside that Event's own wait, holding its lock) and neither is logging
    stop: list[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        stop.append(signum)

    previous = signal.signal(signal.SIGTERM, on_signal)

    def on_transport(event: Any) -> None:
        try:
            import zenoh

            t = event.transport
            what = "connected" if event.kind == zenoh.SampleKind.PUT else "disconnected"
            print(f"  {what}: {t.whatami} {t.zid}", flush=True)
        except Exception as exc:  # never let a print kill zenoh's thread
            log.debug("transport event: %s", exc)

    listener = None
    try:
        listener = session.info.declare_transport_events_listener(on_transport)
    except Exception as exc:  # unstable API: optional
        log.debug("no transport events: %s", exc)

    where = ", ".join(listen)
    extra = f"; connecting to {', '.join(connect)}" if connect else ""
    auth = (f"; TLS as {security.name!r}, client certificates required, publishing: "
            f"{', '.join(security.stations)}; subscribing also: "
            f"{', '.join(security.clients) or '-'}") if security is not None else \
        "; unauthenticated"
    print(f"stlfleet bus router {session.zid()} listening on {where}{extra}{auth} "
          "(Ctrl-C to stop)", flush=True)
    try:
        while not stop:
            time.sleep(0.1)
        log.info("signal %d: stopping", stop[0])
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        if listener is not None:
            try:
                listener.undeclare()
            except Exception as exc:
                log.debug("undeclare listener: %s", exc)
        session.close()
        print("stlfleet bus router stopped", flush=True)
    return 0
