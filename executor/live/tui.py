"""The live terminal view of a flight (rich ``Live``), refreshed at ~4 Hz in its own thread.

Per vehicle: mode, armed, height above its ground, what the executor commands it to do (offboard,
hold, land), position (mission ENU), deviation from the setpoint being flown, battery, link
quality and the next task of its route; plus the phase, the mission time, an interrupt level and
the last events (while landing after Ctrl-C the height column shows each vehicle coming down).
Reading the state is a snapshot per vehicle, so the view never holds a lock the streamer needs.
When stdout is not a terminal (or ``--no-tui``) :class:`PlainReporter` prints events as lines.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from typing import Any

import numpy as np
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

LEVEL_STYLE = {"info": "", "warning": "yellow", "error": "bold red"}


def next_task(plan: Any, vid: str, t: float) -> str:
    """The first task of ``vid``'s route that is not finished at mission time ``t``."""
    visits = plan.assignment.get(vid, []) if plan is not None else []
    for v in visits:
        if math.isnan(t) or v.end >= t:
            side = f"/{v.side_id}" if v.side_id else ""
            return f"{v.task_id}{side} @{v.start:.1f}s"
    return "home" if visits else "-"


# said while the links come up: the silence between "connecting to" and the first vehicle
# line (heartbeats, the position origin, parameters: several seconds on PX4)
CONNECT_WAIT = ("waiting for each vehicle's heartbeat, position origin and parameters "
                "(up to --connect-timeout)…")


class PlainReporter:
    """Events as one line each (``--no-tui`` or non-TTY output). While the links come up (the
    ``connect`` event until the next one) a progress line says what is awaited: a transient
    spinner on a terminal, one line otherwise."""

    def __init__(self, console: Console | None = None) -> None:
        self.console = console or Console(highlight=False)
        self._status: Any = None

    def _stop_status(self) -> None:
        if self._status is not None:
            self._status.stop()
            self._status = None

    def __call__(self, event: Any) -> None:
        if event.level == "debug":  # in the flight log only
            return
        self._stop_status()
        style = LEVEL_STYLE.get(event.level, "")
        self.console.print(Text(f"[{event.t:8.2f}] {event.text}", style=style))
        if getattr(event, "kind", None) == "connect" and str(event.text).startswith(
                "connecting to"):
            if self.console.is_terminal:
                self._status = self.console.status(CONNECT_WAIT)
                self._status.start()
            else:
                self.console.print(Text(f"{'':11}{CONNECT_WAIT}", style="dim"))

    def close(self) -> None:
        """Stop a progress line still shown (the flight ended while connecting)."""
        self._stop_status()


class FlightView:
    """``with FlightView(flight): flight.run()``; events go to the view's log pane."""

    def __init__(self, flight: Any, console: Console | None = None, refresh_hz: float = 4.0,
                 events_shown: int = 6) -> None:
        self.flight = flight
        self.console = console or Console()
        self.period = 1.0 / refresh_hz
        self.events: deque[Any] = deque(maxlen=events_shown)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tui", daemon=True)
        self._live: Live | None = None

    def __call__(self, event: Any) -> None:
        """Use as the flight's ``notify``: keeps the last events for the pane (not the
        ``debug`` ones: those are for the flight log)."""
        if event.level != "debug":
            self.events.append(event)

    def __enter__(self) -> FlightView:
        self._live = Live(self.render(), console=self.console, auto_refresh=False,
                          transient=False)
        self._live.start()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._live is not None:
            self._live.update(self.render(), refresh=True)
            self._live.stop()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            try:
                self._live.update(self.render(), refresh=True)  # type: ignore[union-attr]
            except Exception:  # noqa: BLE001 - the view must never take the flight down
                pass

    def render(self) -> Group:
        f = self.flight
        t = f.mission_time()
        level = getattr(f, "interrupt_level", 0)
        head = Text(f"{f.mission.name}  phase {f.phase}  mission t = "
                    + ("—" if math.isnan(t) else f"{t:6.2f} s")
                    + (f"  interrupt {level} (Ctrl-C again: "
                       + ("land now" if level == 1 else "exit") + ")" if 0 < level < 3 else ""),
                    style="bold yellow" if level else "bold")
        table = Table(expand=False, pad_edge=False)
        for col in ("vehicle", "mode", "armed", "height", "control", "position [m]", "dev [m]",
                    "battery", "link hb/loss/rtt", "next task"):
            table.add_column(col, no_wrap=True)
        streamer = f.streamer
        for vid, drv in f.drivers.items():
            s = drv.state()
            pos = "—" if s.position is None else "{:.2f},{:.2f},{:.2f}".format(*s.position)
            dev = "—"
            seg = streamer.segments.get(vid) if streamer is not None else None
            if seg is not None and s.position is not None and streamer.j >= 0:
                enu, _ = seg.row(streamer.j)
                dev = f"{float(np.linalg.norm(s.position - enu[0:3])):.2f}"
            bat = "—" if s.battery_remaining is None else f"{100 * s.battery_remaining:.0f} %"
            link = "—" if s.link is None else (
                f"{s.link.heartbeat_age:.1f}s {100 * s.link.loss:.0f}% "
                + ("?" if s.link.latency_ms is None else f"{s.link.latency_ms:.0f}ms"))
            mode_style = "bold red" if vid in f.lost else ""
            height = "—"
            height_of = getattr(f, "height", None)
            if height_of is not None and s.position is not None:
                h = height_of(vid, s)
                height = "—" if not math.isfinite(h) else f"{h:.1f} m"
            exp = getattr(f, "expectation", None)
            control = exp(vid).intent if exp is not None else "—"
            if vid in f.lost:
                control = "released"
            table.add_row(vid, Text(s.mode, style=mode_style), "yes" if s.armed else "no",
                          height, control, pos, dev, bat, link, next_task(f.plan, vid, t))
        log_lines = [Text(f"[{e.t:8.2f}] {e.text}", style=LEVEL_STYLE.get(e.level, ""))
                     for e in list(self.events)]
        return Group(head, table, *log_lines)
