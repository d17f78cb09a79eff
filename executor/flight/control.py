"""Who commands each vehicle now, and which flight mode that command puts it in.

One table per flight (:class:`ControlTable`) is the single source of truth for "what does the
executor expect of this vehicle now". The flight loop writes it *before* it sends a command (so
a mode change that the command causes is never seen before the expectation), the monitor and the
flight's own mode watch read it:

=========  =============================================  ==========================================
intent     set when                                       a mode change away from it means
=========  =============================================  ==========================================
none       not (yet) controlled, or released              nothing (not ours)
offboard   offboard entry (PX4 OFFBOARD, ArduPilot        pilot takeover or autopilot failsafe: the
           GUIDED), takeoff, transit, mission             vehicle is released, the monitor reassigns
hold       the executor commanded its hold mode (PX4      pilot takeover during an interrupt: it is
           AUTO.LOITER, ArduPilot BRAKE)                  left to the pilot and reported
land       the executor commanded LAND                    pilot takeover or a failsafe (e.g. RTL)
disarm     the executor disarms it on the ground          nothing
=========  =============================================  ==========================================

A hold or land the executor commanded is therefore never "lost offboard control", never starts
attrition or a replan.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

INTENTS = ("none", "offboard", "hold", "land", "disarm")


@dataclass(frozen=True)
class Expectation:
    """What the executor expects of one vehicle: ``intent`` and the autopilot's mode name for it
    (None for ``none`` and ``disarm``), since executor-clock time ``since``, and why."""

    intent: str = "none"
    mode: str | None = None
    since: float = 0.0
    reason: str = ""

    @property
    def offboard(self) -> bool:
        return self.intent == "offboard"

    @property
    def commanded(self) -> bool:
        """The executor commands this vehicle (any intent but ``none``)."""
        return self.intent != "none"


class ControlTable:
    """Thread-safe vehicle id → :class:`Expectation`."""

    def __init__(self, vehicle_ids: list[str]) -> None:
        self._lock = threading.Lock()
        self._table: dict[str, Expectation] = {vid: Expectation() for vid in vehicle_ids}

    def set(self, vid: str, intent: str, mode: str | None, since: float,
            reason: str = "") -> Expectation:
        if intent not in INTENTS:
            raise ValueError(f"unknown intent {intent!r}")
        exp = Expectation(intent, mode, since, reason)
        with self._lock:
            self._table[vid] = exp
        return exp

    def get(self, vid: str) -> Expectation:
        with self._lock:
            return self._table.get(vid, Expectation())

    def snapshot(self) -> dict[str, Expectation]:
        with self._lock:
            return dict(self._table)

    def with_intent(self, *intents: str) -> list[str]:
        with self._lock:
            return sorted(v for v, e in self._table.items() if e.intent in intents)
