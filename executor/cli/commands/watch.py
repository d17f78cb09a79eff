"""``executor watch``: the live status bus as a table of vehicles and recent events.

Reads exactly what the monitor and the replanner read (:class:`executor.bus.bus.StatusCache`).
It connects as a Zenoh *client* to ``--bus`` (default the local rendezvous
``tcp/127.0.0.1:7447``, held by the first ``executor fly`` or by ``executor bus``), so it works
through a router on another machine too. With ``--bus-credentials DIR`` it joins the
authenticated TLS bus (default ``tls/127.0.0.1:7447``) with the ``watch`` certificate (or
``--bus-name``). Each row shows the publishing station and session; ``--session`` and
``--station`` keep only one. Strings from the bus are shown with control characters replaced
(no terminal escapes from a forged message).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rich.console import RenderableType

    from executor.bus.auth import BusSecurity
    from executor.bus.bus import Bus, CachedStatus, EventLog, StatusCache

NAME = "watch"
HELP = "Show the live status bus: vehicles, link, progress, plan version, rates, events."

log = logging.getLogger(__name__)

STALE_S = 1.0          # a status older than this is shown as stale
PROMISED_RATE_HZ = 5.0  # the bus promises >= 5 Hz per vehicle
ONCE_DEFAULT_S = 1.5    # collection window of --once without --duration
SESSION_SHOWN = 8       # characters of the session id shown in the table
_CONTROL_RE = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def _safe(text: object, limit: int = 48) -> str:
    """A bus string fit for the terminal: control characters (ESC...) as U+FFFD, cut."""
    out = _CONTROL_RE.sub("\ufffd", str(text))
    return out if len(out) <= limit else out[: limit - 1] + "…"


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number of seconds")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from executor.bus.auth import add_bus_security_arguments

    parser.add_argument("--bus", action="append", metavar="ENDPOINT", default=None,
                        help="Zenoh endpoint to connect to, repeatable "
                             "(default tcp/127.0.0.1:7447; tls/127.0.0.1:7447 with "
                             "--bus-credentials)")
    parser.add_argument("--mission", default="*", metavar="NAME",
                        help="mission to watch (default: all)")
    parser.add_argument("--session", default=None, metavar="ID",
                        help="show only messages of this flight session id")
    parser.add_argument("--station", default=None, metavar="NAME",
                        help="show only messages published by this ground station")
    add_bus_security_arguments(parser, default_name="watch")
    parser.add_argument("--once", action="store_true",
                        help=f"collect for --duration (default {ONCE_DEFAULT_S} s), print one "
                             "snapshot and exit (exit 1 if no vehicle was seen)")
    parser.add_argument("--duration", type=_positive, default=None, metavar="S",
                        help="stop after S seconds")
    parser.add_argument("--json", action="store_true",
                        help="print raw bus messages, one JSON object per line")
    parser.add_argument("--events", type=int, default=8, metavar="N",
                        help="recent events to show (default 8)")


# --------------------------------------------------------------------------- rendering


def _fmt(x: float | None, spec: str = ".1f", unit: str = "") -> str:
    if x is None or not math.isfinite(x):
        return "–"
    return f"{x:{spec}}{unit}"


def _link_cell(c: CachedStatus) -> tuple[str, str]:
    link = c.status.link
    latency_ms = None if link.latency_s is None else link.latency_s * 1e3
    text = (f"{_fmt(link.heartbeat_age_s, '.1f', 's')}/{_fmt(link.loss_pct, '.0f', '%')}/"
            f"{_fmt(latency_ms, '.0f', 'ms')}")
    bad = (link.heartbeat_age_s is not None and link.heartbeat_age_s > 2.0) or (
        link.loss_pct is not None and link.loss_pct > 10.0)
    return text, "red" if bad else ""


def _progress_cell(c: CachedStatus) -> str:
    p = c.status.progress
    text = f"{p.tasks_done}/{p.tasks_total}"
    if p.current_task or p.next_task:
        text += f" {p.current_task or '–'}→{p.next_task or '–'}"
    return text


def render(cache: StatusCache, events: EventLog | None = None, *, title: str = "stlfleet bus",
           n_events: int = 8, now_mono: float | None = None) -> RenderableType:
    """The watch screen: one row per vehicle, then the last ``n_events`` events."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    now = time.monotonic() if now_mono is None else now_mono
    rows = cache.snapshot()
    missions = {c.mission for c in rows}
    table = Table(title=f"{title} — {len(rows)} vehicle(s)", title_justify="left",
                  expand=False, pad_edge=False)
    if len(missions) > 1:
        table.add_column(Text("mission"))
    for name, justify in (("vehicle", "left"), ("station/session", "left"),
                          ("mode", "left"), ("armed", "left"),
                          ("E N U [m]", "right"), ("|v| [m/s]", "right"),
                          ("battery", "right"), ("link hb/loss/lat", "left"),
                          ("progress", "left"), ("plan", "right"), ("rate [Hz]", "right"),
                          ("age [s]", "right")):
        table.add_column(Text(name), justify=justify, no_wrap=True)  # type: ignore[arg-type]
    for c in rows:
        s = c.status
        age = c.age(now)
        stale = age > STALE_S
        pos = " ".join(_fmt(x, ".2f") for x in s.position)
        b = s.battery
        batt = _fmt(b.remaining_pct, ".0f", "%")
        if b.voltage_v is not None:
            batt += f" {_fmt(b.voltage_v, '.1f', 'V')}"
        batt_style = "red" if b.remaining_pct is not None and b.remaining_pct < 20 else ""
        link_text, link_style = _link_cell(c)
        cells: list[Any] = [Text(_safe(c.mission))] if len(missions) > 1 else []
        origin = f"{_safe(s.station or '–', 24)}/{_safe(s.session[:SESSION_SHOWN] or '–')}"
        cells += [
            Text(_safe(s.vehicle), style="bold"),
            Text(origin, style="dim"),
            Text(_safe(s.mode or "–", 24)),
            Text("yes", style="green") if s.armed else Text("no", style="dim"),
            pos,
            _fmt(s.speed, ".2f"),
            Text(batt, style=batt_style),
            Text(link_text, style=link_style),
            Text(_safe(_progress_cell(c), 40)),
            f"v{s.plan_version}",
            Text(_fmt(c.rate_hz, ".1f"),
                 style="yellow" if c.rate_hz < PROMISED_RATE_HZ else ""),
            Text(_fmt(age, ".1f"), style="red" if stale else ""),
        ]
        table.add_row(*cells, style="dim" if stale else None)
    parts: list[Any] = [table]
    if events is not None and n_events > 0:
        recent = events.recent(n_events)
        ev = Table(title=f"recent events ({events.total} total)", title_justify="left",
                   pad_edge=False)
        for name in ("t [s]", "vehicle", "station", "kind", "severity", "message"):
            ev.add_column(Text(name))
        colours = {"warning": "yellow", "error": "red", "critical": "bold red"}
        for r in recent:
            e = r.event
            ev.add_row(_fmt(e.t_mission, ".1f"), Text(_safe(e.vehicle)),
                       Text(_safe(e.station or "–", 24)), Text(_safe(e.kind, 24)),
                       Text(e.severity, style=colours.get(e.severity, "")),
                       Text(_safe(e.message, 120)))
        parts.append(ev)
    return Group(*parts)


def snapshot_json(cache: StatusCache, events: EventLog | None) -> list[str]:
    """``--once --json``: the latest status per vehicle, then the events seen, as JSON lines."""
    lines = [c.status.to_json() for c in cache.snapshot()]
    if events is not None:
        lines += [r.event.to_json() for r in events.recent()]
    return lines


# --------------------------------------------------------------------------- running


NO_BUS_HINT = ("nothing answers there: no flight (executor fly / dry-run / demo) and no router "
               "(executor bus) is running on it; start one, or give --bus ENDPOINT")


def _open_client(mission: str, endpoints: list[str], deadline: float | None,
                 security: BusSecurity | None = None) -> Bus:
    """Connect as a client, retrying while nothing answers (until ``deadline``)."""
    from executor.bus.bus import Bus, BusError

    warned = False
    while True:
        try:
            return Bus.open(mission, connect=endpoints, mode="client", security=security)
        except BusError:
            if deadline is not None and time.monotonic() >= deadline:
                raise
            if not warned:
                print(f"executor watch: waiting for the bus at {', '.join(endpoints)}: "
                      f"{NO_BUS_HINT}", file=sys.stderr)
                warned = True
            time.sleep(0.5)


def run(args: argparse.Namespace) -> int:
    from executor.bus.auth import bus_security_from_args
    from executor.bus.bus import BusError, check_endpoints, default_endpoint, validate_name

    try:  # InputError is a ValueError
        security = bus_security_from_args(args, default_name="watch")
        endpoints = args.bus or [default_endpoint(security)]
        try:
            check_endpoints(endpoints, security)
        except ValueError as exc:
            raise ValueError(f"--bus: {exc}") from None
        validate_name(args.mission, "--mission", wildcard=True)
        session = getattr(args, "session", None)
        station = getattr(args, "station", None)
        if session is not None:
            validate_name(session, "--session")
        if station is not None:
            validate_name(station, "--station")
        if args.events < 0:
            raise ValueError(f"--events {args.events}: must be >= 0")
    except ValueError as exc:
        print(f"executor watch: error: {exc}", file=sys.stderr)
        return 2

    duration = args.duration if args.duration is not None else (
        ONCE_DEFAULT_S if args.once else None)
    start = time.monotonic()
    deadline = None if duration is None else start + duration
    try:
        bus = _open_client(args.mission, endpoints, deadline, security)
    except BusError as exc:
        hint = f" — {NO_BUS_HINT}" if "nable to connect" in str(exc) else ""
        print(f"executor watch: error: {exc}{hint}", file=sys.stderr)
        return 1
    try:
        cache = bus.status_cache(session=session, station=station)
        events = bus.event_log(max(args.events, 100), session=session, station=station)
        if args.json and not args.once:
            return _stream_json(bus, deadline, session=session, station=station)
        if args.once:
            _sleep_until(deadline)
            if args.json:
                for line in snapshot_json(cache, events):
                    print(line)
            else:
                from rich.console import Console

                console = Console(width=None if sys.stdout.isatty() else 160)
                console.print(render(cache, events, title=_title(args, endpoints),
                                     n_events=args.events))
            if not len(cache):
                print(f"executor watch: no vehicle status within {duration:g} s",
                      file=sys.stderr)
                return 1
            return 0
        return _live(cache, events, args, endpoints, deadline)
    except KeyboardInterrupt:
        return 0
    finally:
        bus.close()


def _title(args: argparse.Namespace, endpoints: list[str]) -> str:
    mission = "all missions" if args.mission == "*" else f"mission {args.mission}"
    only = "".join(f" — {what} {value}" for what, value in (
        ("session", getattr(args, "session", None)), ("station", getattr(args, "station", None)))
        if value)
    auth = " (TLS)" if getattr(args, "bus_credentials", None) else ""
    return f"stlfleet bus — {mission}{only} — {', '.join(endpoints)}{auth}"


def _sleep_until(deadline: float | None, stop: threading.Event | None = None) -> None:
    stop = stop or threading.Event()
    while deadline is None or time.monotonic() < deadline:
        remaining = 0.05 if deadline is None else max(0.0, deadline - time.monotonic())
        if stop.wait(min(0.05, remaining)):
            return


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def _stream_json(bus: Bus, deadline: float | None, *, session: str | None = None,
                 station: str | None = None) -> int:
    lock = threading.Lock()
    closed = threading.Event()  # stdout went away (e.g. piped into `head`)

    def emit(_key: str, payload: str) -> None:
        if closed.is_set():
            return
        # payloads passed the bus's size/UTF-8/depth checks: parsing them is safe
        needs_parse = "\n" in payload or "\r" in payload or session or station
        if needs_parse:
            try:
                data = json.loads(payload, parse_constant=_no_constant)
            except ValueError:
                return  # not JSON (or NaN tokens): skipped
            if not isinstance(data, dict) or (session and data.get("session") != session) \
                    or (station and data.get("station") != station):
                return
            # one message per line: re-encode only if the payload is not compact JSON
            line = json.dumps(data, separators=(",", ":")) if "\n" in payload or \
                "\r" in payload else payload
        else:
            line = payload
        with lock:
            try:
                sys.stdout.write(line + "\n")
                sys.stdout.flush()
            except (BrokenPipeError, ValueError):
                closed.set()

    bus.subscribe_raw(emit)
    _sleep_until(deadline, closed)
    if closed.is_set():  # keep Python from complaining about the closed pipe at exit
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except OSError:
            pass
    return 0


def _live(cache: StatusCache, events: EventLog, args: argparse.Namespace,
          endpoints: list[str], deadline: float | None) -> int:
    from rich.live import Live

    title = _title(args, endpoints)
    with Live(render(cache, events, title=title, n_events=args.events),
              refresh_per_second=4, transient=False) as live:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.25)
            live.update(render(cache, events, title=title, n_events=args.events))
    return 0
