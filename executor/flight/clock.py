"""Executor time: monotonic seconds scaled by the speedup K (vehicle time), optionally in
lockstep with simulated vehicles."""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, Protocol

#: wall seconds between the lockstep pacer's publications (the station's heartbeat to the
#: simulated vehicles while no other thread reads the clock)
PACER_S = 0.004
#: wall seconds within which a lockstep clock reuses the bound it read last
BOUND_REUSE_S = 0.0005
#: wall seconds between a waiting thread's looks at a clock the vehicles hold
HELD_RECHECK_S = 0.0005
#: wall seconds a clock held at a tick's time may pass it (floating-point rounding of b + t/K)
EPS_S = 1e-7


class LockstepMember(Protocol):
    """A station's seat in a fleet's lockstep (:class:`sitl_mock.lockstep.Lockstep`)."""

    def publish(self, position: float) -> None: ...
    def bound(self, now: float | None = None) -> float: ...
    def close(self) -> None: ...


class Clock:
    """Executor time: monotonic seconds since creation, scaled by ``speedup`` K (vehicle time).

    At K = 5 one wall second is five clock seconds, as in the mocks at the same speedup, so
    every period and timeout written in vehicle seconds scales.

    With ``lockstep`` (simulated vehicles on this machine) the clock reads

        t = K (m − b − σ),   σ ≥ 0 the slip,

    m the monotonic time and b the creation time, and never runs ahead of the slowest vehicle by
    more than the lockstep's lead, nor past :attr:`progress_cap` (the streamer's next tick: the
    mission clock waits for the setpoints it owes, so no tick is skipped), nor past the wake-up
    of a thread in :meth:`poll` or the present time while a thread is in :meth:`held`: whenever
    b + t/K would pass a bound the clock holds there and the excess becomes slip σ (it never
    jumps to catch up). It publishes how far it has got; a pacer thread publishes every
    :data:`PACER_S` so that the vehicles are held only while this process really cannot run.

    With ``pace`` instead (vehicles that do not wait for the station: real autopilots, their
    SITL) only the pace's bound holds the clock (:mod:`executor.flight.pace`: the vehicles' own
    clocks); the station's own threads never do, as without lockstep.
    """

    def __init__(self, speedup: float = 1.0, lockstep: LockstepMember | None = None,
                 pace: LockstepMember | None = None) -> None:
        if not speedup > 0:
            raise ValueError("speedup must be positive")
        if lockstep is not None and pace is not None:
            raise ValueError("a clock is in lockstep or paced, not both")
        self.speedup = float(speedup)
        self._t0 = time.monotonic()
        self.lockstep = lockstep
        self.pace = pace
        self._member = lockstep if lockstep is not None else pace
        #: clock time the clock may not pass until the station's work up to it is out (the
        #: streamer's next tick; None: no such bound)
        self.progress_cap: Callable[[], float] | None = None
        self._slip = 0.0
        self._pos = self._t0  # schedule position b + t/K last returned
        self._bound_at = -1.0
        self._bound = float("inf")
        self._mx = threading.Lock()
        self._pollers: dict[int, float] = {}  # thread id -> clock time it wakes at (poll)
        self._stop = threading.Event()
        self._pacer: threading.Thread | None = None
        if lockstep is not None:
            self._pacer = threading.Thread(target=self._pace, name="lockstep-pacer",
                                           daemon=True)
            self._pacer.start()

    @classmethod
    def in_lockstep(cls, speedup: float, path: Any) -> Clock:
        """A clock that joins the lockstep file ``path`` as a station."""
        from sitl_mock.lockstep import STATION, Lockstep

        return cls(speedup, Lockstep(path, STATION))

    @property
    def slip(self) -> float:
        """Wall seconds the clock was held behind K x wall time by the lockstep."""
        return self._slip

    def now(self) -> float:
        member = self._member
        if member is None:
            return (time.monotonic() - self._t0) * self.speedup
        with self._mx:
            # read under the lock: a thread descheduled between reading the time and taking the
            # lock would otherwise apply the slip of a later hold to an earlier time (backwards)
            m = time.monotonic()
            pos = max(m - self._slip, self._pos)
            fresh = m - self._bound_at > BOUND_REUSE_S
            if fresh:
                self._bound_at = m
                self._bound = member.bound(m)
            limit = self._bound
            if self.lockstep is not None:
                cap = self.progress_cap
                held = min(self._pollers.values(), default=math.inf)
                if cap is not None:
                    held = min(held, cap())
                if held < math.inf:
                    # (+ EPS_S: the position must give back at least the cap's own clock time)
                    limit = min(limit, self._t0 + held / self.speedup + EPS_S)
            if pos > limit:
                pos = max(limit, self._pos)
                self._slip = m - pos
            self._pos = pos
            if fresh:
                member.publish(pos)
            return (pos - self._t0) * self.speedup

    def wall(self, t: float) -> float:
        """The ``time.monotonic()`` at clock time ``t`` (if the clock is not held until then)."""
        return self._t0 + self._slip + t / self.speedup

    def sleep(self, dt: float) -> None:
        if dt <= 0:
            return
        if self._member is None:
            time.sleep(dt / self.speedup)
            return
        self.wait_until(self.now() + dt)

    def wait_until(self, t: float, stop: threading.Event | None = None) -> bool:
        """Block until the clock reads ``t`` (True) or ``stop`` is set (False).

        The wall time of ``t`` only moves later (the slip only grows), so sleeping until the
        present estimate never oversleeps; a thread that wakes to find the clock held looks
        again every :data:`HELD_RECHECK_S`."""
        while True:
            if stop is not None and stop.is_set():
                return False
            left = self.wall(t) - time.monotonic()
            if left <= 0:
                if self._member is None or self.now() >= t:
                    return True
                left = HELD_RECHECK_S  # held by the vehicles: look again shortly
            if stop is not None:
                if stop.wait(left):
                    return False
            else:
                time.sleep(left)

    def poll(self, wall: float = 0.01) -> None:
        """One period of a polling loop: ``wall`` seconds; in lockstep ``wall`` x K of clock
        time, during which the clock waits for this thread (it does not pass the wake-up time
        until the thread has woken), so that what the loop decides happens at the same
        simulated time however late the machine lets the thread run."""
        if self.lockstep is None:
            time.sleep(wall)
            return
        me = threading.get_ident()
        target = self.now() + wall * self.speedup
        with self._mx:
            self._pollers[me] = target
        try:
            self.wait_until(target)
        finally:
            with self._mx:
                self._pollers.pop(me, None)

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        """In lockstep, the clock does not pass its present time while the block runs (this
        thread's decision is made at one simulated instant); otherwise nothing."""
        if self.lockstep is None:
            yield
            return
        me = threading.get_ident()
        with self._mx:
            self._pollers[me] = (self._pos - self._t0) * self.speedup
        try:
            yield
        finally:
            with self._mx:
                self._pollers.pop(me, None)

    def _pace(self) -> None:
        while not self._stop.wait(PACER_S):
            self.now()

    def close(self) -> None:
        """Leave the lockstep (the vehicles stop waiting for this station)."""
        self._stop.set()
        if self._pacer is not None and self._pacer is not threading.current_thread():
            self._pacer.join(timeout=1.0)
        if self._member is not None:
            self._member.close()
