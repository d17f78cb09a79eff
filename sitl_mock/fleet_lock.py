"""At most B simulated vehicles at once across processes (parallel test workers).

A mock fleet runs in real time at its speed-up K: it needs its share of the CPU when it needs
it, or its simulated clock slips behind K x wall time. Parallel test workers on a small
machine would otherwise fly several fleets at once and starve them. With the environment
variable :data:`ENV_LOCK` set to a path prefix, :class:`sitl_mock.launcher.MockFleet` of n
vehicles holds min(n, B) of the B = :data:`ENV_SLOTS` exclusive ``flock`` slots ``PREFIX.0`` …
``PREFIX.B-1`` (all or none: never a partial hold that could deadlock) from :meth:`start`
until :meth:`stop`; unset, nothing is locked. B = 6 (the default) lets the test suite's two
workers fly a three-vehicle fleet each: a fleet in lockstep with its ground station
(:mod:`sitl_mock.lockstep`) loses nothing when the cores are shared, it only runs slower (the
onboard agents' fleets are not in lockstep: their tests fly at x2 to leave them room), and
two flights keep both cores busy where one left the other idle. A smaller B makes them take
turns (``SITL_MOCK_FLEET_SLOTS=3``: one three-vehicle fleet at a time).

* Re-entrant per process (a test that starts a second fleet while the first runs does not
  wait for itself), and a holder's child processes inherit :data:`ENV_HELD`, so a command-line
  dry run started by a test that already flies a fleet does not wait for its parent.
* Never a deadlock: a fleet that waited :data:`WAIT_S` wall seconds for a slot starts anyway
  (with a warning): a fleet leaked by a broken test slows the others, it does not hang them.
"""

from __future__ import annotations

import fcntl
import logging
import os
import threading
import time

log = logging.getLogger("sitl_mock.fleet_lock")

ENV_LOCK = "SITL_MOCK_FLEET_LOCK"
ENV_SLOTS = "SITL_MOCK_FLEET_SLOTS"
ENV_HELD = "SITL_MOCK_FLEET_LOCK_HELD"
WAIT_S = 240.0
POLL_S = 0.05

DEFAULT_SLOTS = 6

_mutex = threading.Lock()
_depth = 0
_fds: list[int] = []


def _slots() -> int:
    try:
        return max(1, int(os.environ.get(ENV_SLOTS, str(DEFAULT_SLOTS))))
    except ValueError:
        return DEFAULT_SLOTS


def _try_take(prefix: str, need: int, budget: int) -> list[int] | None:
    """``need`` free slots of ``budget``, all locked, or None (nothing kept)."""
    got: list[int] = []
    for i in range(budget):
        f = os.open(f"{prefix}.{i}", os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(f)
            continue
        got.append(f)
        if len(got) == need:
            return got
    for f in got:
        fcntl.flock(f, fcntl.LOCK_UN)
        os.close(f)
    return None


def acquire(vehicles: int = 1) -> bool:
    """Take the slots of a fleet of ``vehicles`` (or join this process's hold); returns
    whether :func:`release` is due."""
    global _depth, _fds
    prefix = os.environ.get(ENV_LOCK)
    if not prefix:
        return False
    with _mutex:
        if _depth > 0:
            _depth += 1
            return True
        if os.environ.get(ENV_HELD):  # a parent process holds the slots for us
            return False
        budget = _slots()
        need = min(max(1, int(vehicles)), budget)
        deadline = time.monotonic() + WAIT_S
        fds = _try_take(prefix, need, budget)
        while fds is None:
            if time.monotonic() > deadline:
                log.warning("no %d mock-vehicle slot(s) free after %.0f s (%s): starting anyway",
                            need, WAIT_S, prefix)
                fds = []
                break
            time.sleep(POLL_S)
            fds = _try_take(prefix, need, budget)
        _fds = fds
        _depth = 1
        os.environ[ENV_HELD] = "1"
        return True


def release() -> None:
    """Give back what :func:`acquire` took (when it returned True)."""
    global _depth, _fds
    with _mutex:
        if _depth == 0:
            return
        _depth -= 1
        if _depth:
            return
        os.environ.pop(ENV_HELD, None)
        fds, _fds = _fds, []
        for f in fds:
            try:
                fcntl.flock(f, fcntl.LOCK_UN)
            finally:
                os.close(f)
