"""Operator interrupts (SIGINT/SIGTERM, or :meth:`Flight.interrupt`), in every phase.

1st: every vehicle the executor armed that is in the air holds, then lands; one still on the
ground is disarmed; each is then confirmed disarmed on the ground from its own telemetry.
During the final landing it simply goes on landing. 2nd: land at once, no hold. 3rd: stop
waiting and return, naming the vehicles still airborne: their own modes (LAND goes on) and
failsafes act. The phases poll :meth:`Interrupts.check`, which raises :class:`Interrupted`.
"""

from __future__ import annotations

import signal
import threading
from typing import TYPE_CHECKING, Any

from executor.flight.events import Interrupted

if TYPE_CHECKING:
    from executor.flight.flight import Flight


class Interrupts:
    """The interrupt level of one flight and its signal handlers."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.level = 0  # the level acted on (only rises)
        self._asked = 0  # the highest level asked for

    def interrupt(self, level: int | None = None) -> None:
        """As SIGINT: raise the level by one (or to ``level``). Safe in a signal handler."""
        f = self.f
        # a second signal can run this handler again before the first returns: the level
        # asked for is taken at once (one event per level), the level acted on only rises
        new = min(3, level if level is not None else self._asked + 1)
        if new <= self._asked:
            return
        self._asked = new
        what = {1: "holding, then landing" if not f.aborting else "landing",
                2: "landing now", 3: "exiting: the vehicles' own modes and failsafes take over"}
        if f.log is not None:
            f.log.operator("interrupt", level=new)
        f._event("interrupt", f"operator interrupt {new}: {what[new]}", level="warning",
                 interrupt=new)
        # after the event: the main thread reacts to the level
        self.level = max(self.level, new)

    def check(self, at_least: int = 1) -> None:
        """Raise :class:`Interrupted` once the level is ``at_least``."""
        if self.level >= at_least:
            raise Interrupted(str(self.level))

    def install(self) -> list[tuple[int, Any]]:
        """SIGINT and SIGTERM interrupt the flight (main thread only); the old handlers."""
        if not self.f.options.install_signal_handlers or \
                threading.current_thread() is not threading.main_thread():
            return []
        old = []

        def handler(signum: int, frame: Any) -> None:
            self.interrupt()

        for sig in (signal.SIGINT, signal.SIGTERM):
            old.append((sig, signal.signal(sig, handler)))
        return old

    @staticmethod
    def restore(old: list[tuple[int, Any]]) -> None:
        for sig, h in old:
            signal.signal(sig, h)
