"""``executor bus``: run a Zenoh router for the status bus.

For fleets whose vehicles and ground stations sit on different machines: start it on one
machine, then point ``executor fly --bus`` and ``executor watch --bus`` at it. No ``zenohd`` is
packaged, so this is a Python zenoh session in ``router`` mode. It listens on loopback only
unless told otherwise, and runs until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from typing import Any

NAME = "bus"
HELP = "Run a Zenoh router for the status bus (vehicles and ground stations on several machines)."

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", default=None,
        help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447; "
             "use e.g. tcp/0.0.0.0:7447 to accept other machines)",
    )
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT", default=None,
        help="another router to connect to, repeatable",
    )


def run(args: argparse.Namespace) -> int:
    from executor.bus import (
        DEFAULT_ENDPOINT,
        BusError,
        endpoint_port,
        is_loopback_endpoint,
        open_session,
        validate_endpoint,
    )

    listen = args.listen or [DEFAULT_ENDPOINT]
    connect = args.connect or []
    try:
        for ep in (*listen, *connect):
            validate_endpoint(ep)
    except ValueError as exc:
        print(f"executor bus: {exc}", file=sys.stderr)
        return 2
    for ep in listen:
        if endpoint_port(ep) == 0:
            print(f"executor bus: --listen {ep}: give an explicit port so others can connect",
                  file=sys.stderr)
            return 2
        if not is_loopback_endpoint(ep):
            log.warning("listening on non-loopback %s: reachable from the network", ep)

    try:
        session = open_session("router", listen, connect)
    except BusError as exc:
        print(f"executor bus: {exc}", file=sys.stderr)
        return 1

    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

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
    print(f"stlfleet bus router {session.zid()} listening on {where}{extra} "
          "(Ctrl-C to stop)", flush=True)
    try:
        while not stop.wait(0.5):
            pass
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
