"""Waiting on vehicles: polls with a deadline that an interrupt cuts short, a command run on
every vehicle at once, and the heights and ground states the phases test."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from executor.flight.events import FlightAborted, Interrupted
from vehicles.state import LandedState, VehicleState

if TYPE_CHECKING:
    from executor.flight.flight import Flight


def wait(f: Flight, cond: Callable[[], bool], timeout: float, what: str,
         interruptible: int = 1) -> None:
    """Poll ``cond`` until true; FlightAborted after ``timeout`` clock seconds, Interrupted at
    interrupt level ``interruptible``."""
    deadline = f.clock.now() + timeout
    while not cond():
        f.interrupts.check(interruptible)
        if f.clock.now() > deadline:
            raise FlightAborted(f"timed out after {timeout:.0f} s waiting for {what}")
        f.clock.poll()


def wait_state(f: Flight, vid: str, cond: Callable[[VehicleState], bool],
               timeout: float) -> bool:
    """Wait up to ``timeout`` clock seconds for ``cond(state)`` of ``vid``."""
    deadline = f.clock.now() + timeout
    while True:
        if cond(f.drivers[vid].state()):
            return True
        if f.clock.now() >= deadline:
            return False
        f.clock.poll()


def sleep_unless(f: Flight, seconds: float, level: int) -> None:
    """Sleep ``seconds`` of clock time, or until interrupt level ``level`` is reached."""
    deadline = f.clock.now() + seconds
    while f.clock.now() < deadline and f.interrupt_level < level:
        f.clock.poll()


def parallel(f: Flight, fn: Callable[[str], Any], vids: Iterable[str],
             abandon_on_interrupt: bool = False) -> dict[str, Any]:
    """Run ``fn(vid)`` for every vehicle at once (daemon threads); results or exceptions
    per vehicle. An :class:`Interrupted` raised by any is raised again here. With
    ``abandon_on_interrupt`` (waits that change nothing on the vehicle: connecting) an
    interrupt stops waiting for them at once."""
    vids = list(vids)
    out: dict[str, Any] = {}
    done = threading.Event()
    lock = threading.Lock()

    def worker(vid: str) -> None:
        try:
            value: Any = fn(vid)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            value = exc
        with lock:
            out[vid] = value
            if len(out) == len(vids):
                done.set()

    if not vids:
        return out
    for vid in vids:
        threading.Thread(target=worker, args=(vid,), name=f"vehicle-cmd-{vid}",
                         daemon=True).start()
    while not done.wait(0.005):
        if abandon_on_interrupt:
            f.interrupts.check()
    for r in out.values():
        if isinstance(r, Interrupted):
            raise Interrupted(str(r))
    return dict(out)


def height(f: Flight, vid: str, s: VehicleState | None = None) -> float:
    """Height (m) above the ground the vehicle stood on at preflight (or its local origin);
    nan without a position."""
    s = s or f.drivers[vid].state()
    if s.position is None:
        return math.nan
    ground = f.ground_z.get(vid)
    if ground is None:
        frame = f.drivers[vid].frame
        ground = float(frame.offset[2]) if frame is not None else 0.0
    return float(s.position[2] - ground)


def down(f: Flight, vid: str, s: VehicleState) -> bool:
    """On the ground by its landed state (or, without one, by its height)."""
    if s.landed == LandedState.ON_GROUND:
        return True
    if s.landed == LandedState.UNDEFINED:
        h = height(f, vid, s)
        return math.isfinite(h) and h < 0.3
    return False
