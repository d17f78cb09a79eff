"""At most N real-time mock fleets at once across processes (parallel test workers).

A mock fleet runs in real time at its speed-up K: it needs its share of the CPU when it needs
it, or its simulated clock slips behind K x wall time. Parallel test workers on a small
machine would otherwise fly several fleets at once and starve them. With the environment
variable :data:`ENV_LOCK` set to a path prefix, :class:`sitl_mock.launcher.MockFleet` holds one
of :data:`ENV_SLOTS` (default 1) exclusive ``flock`` slots, ``PREFIX.0`` … ``PREFIX.N-1``,
from :meth:`start` until :meth:`stop`; unset, nothing is locked.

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

_mutex = threading.Lock()
_depth = 0
_fd: int | None = None


def _slots() -> int:
    try:
        return max(1, int(os.environ.get(ENV_SLOTS, "1")))
    except ValueError:
        return 1


def acquire() -> bool:
    """Take a fleet slot (or join this process's); returns whether :func:`release` is due."""
    global _depth, _fd
    prefix = os.environ.get(ENV_LOCK)
    if not prefix:
        return False
    with _mutex:
        if _depth > 0:
            _depth += 1
            return True
        if os.environ.get(ENV_HELD):  # a parent process holds the slot for us
            return False
        deadline = time.monotonic() + WAIT_S
        fd = None
        while fd is None:
            for i in range(_slots()):
                f = os.open(f"{prefix}.{i}", os.O_RDWR | os.O_CREAT, 0o600)
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    os.close(f)
                    continue
                fd = f
                break
            if fd is None:
                if time.monotonic() > deadline:
                    log.warning("no mock-fleet slot free after %.0f s (%s): starting anyway",
                                WAIT_S, prefix)
                    break
                time.sleep(POLL_S)
        _fd = fd
        _depth = 1
        os.environ[ENV_HELD] = "1"
        return True


def release() -> None:
    """Give back what :func:`acquire` took (when it returned True)."""
    global _depth, _fd
    with _mutex:
        if _depth == 0:
            return
        _depth -= 1
        if _depth:
            return
        os.environ.pop(ENV_HELD, None)
        if _fd is not None:
            try:
                fcntl.flock(_fd, fcntl.LOCK_UN)
            finally:
                os.close(_fd)
            _fd = None
