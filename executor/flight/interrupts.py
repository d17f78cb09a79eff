"""Operator interrupts (SIGINT/SIGTERM, or :meth:`Flight.interrupt`), in every phase.

1st: every vehicle the executor armed that is in the air holds, then lands; one still on the
ground is disarmed; each is then confirmed disarmed on the ground from its own telemetry.
During the final landing it simply goes on landing. 2nd: land at once, no hold. 3rd: stop
waiting and return, naming the vehicles still airborne: their own modes (LAND goes on) and
failsafes act. The phases poll :meth:`Interrupts.check`, which raises :class:`Interrupted`.
"""

from __future__ import annotations

import logging
import queue
import signal
import threading
from typing import TYPE_CHECKING, Any

from executor.flight.events import Interrupted

if TYPE_CHECKING:
    from executor.flight.flight import Flight

log = logging.getLogger(__name__)


class Interrupts:
    """The interrupt level of one flight and its signal handlers."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.level = 0  # the level acted on (only rises)
        self._asked = 0  # the highest level asked for
        self._signals: queue.SimpleQueue[int | None] | None = None
        self._dispatcher: threading.Thread | None = None

    def interrupt(self, level: int | None = None) -> None:
        """As SIGINT: raise the level by one (or to ``level``). Called by the signal
        dispatcher (:meth:`install`) or directly, never from inside a signal handler: it
        takes the log's and the event bus's locks."""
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
        """SIGINT and SIGTERM interrupt the flight (main thread only); the old handlers.

        The handler only queues the signal (``SimpleQueue.put`` is safe in a signal handler)
        and a dispatcher thread calls :meth:`interrupt`. Python runs a handler in the main
        thread between two of its bytecodes, possibly while that thread holds a lock the
        interrupt takes (the lockstep clock's, the flight log's queue, an Event's): acting in
        the handler itself would then wait for its own thread for ever."""
        if not self.f.options.install_signal_handlers or \
                threading.current_thread() is not threading.main_thread():
            return []
        signals: queue.SimpleQueue[int | None] = queue.SimpleQueue()

        def dispatch() -> None:
            while signals.get() is not None:
                try:
                    self.interrupt()
                except Exception:  # noqa: BLE001 - the next signal must still be taken
                    log.exception("operator interrupt failed")

        self._signals = signals
        self._dispatcher = threading.Thread(target=dispatch, name="interrupt-dispatch",
                                            daemon=True)
        self._dispatcher.start()

        def handler(signum: int, frame: Any) -> None:
            signals.put(signum)

        old = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            old.append((sig, signal.signal(sig, handler)))
        return old

    def restore(self, old: list[tuple[int, Any]]) -> None:
        """Put back the handlers ``install`` replaced and end its dispatcher (after the
        signals queued before, which it still takes)."""
        for sig, h in old:
            signal.signal(sig, h)
        if self._signals is not None and self._dispatcher is not None:
            self._signals.put(None)
            self._dispatcher.join(timeout=5.0)
            self._signals = self._dispatcher = None
