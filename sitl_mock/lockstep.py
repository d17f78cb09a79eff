"""Lockstep between simulated vehicles and the ground station that flies them.

A mock vehicle's clock runs at K x wall time, and so does the ground station's. On a machine
whose cores are shared, either process can be descheduled for a few hundred milliseconds: the
vehicle then sees no setpoint for longer than its offboard-loss timeout (COM_OF_LOSS_T, in
simulated seconds: 0.2 s of wall time at K = 5) and fails safe, or the station sees no telemetry
and calls the vehicle lost, although nothing in the simulated world went wrong. PX4's SITL
solves the same problem with its simulators by lockstep; this module does it for the mocks.

Every member (a vehicle or a station) publishes its progress as a *schedule position*

    S_i = b_i + t_i / K        (CLOCK_MONOTONIC seconds, the same in every process),

b_i the monotonic time at which its clock read 0 and t_i the simulated time it has reached
(a vehicle: the physics it has stepped and sent; a station: the setpoints it has sent). A
member's clock may run ahead of the slowest live member of the *other* role by at most the lead
L (simulated seconds):

    S_i <= min_j S_j + L / K.

So a vehicle never waits more than L + Ts of simulated time for a setpoint the station owed it,
and the station never waits more than L for telemetry a vehicle owed it, however the machine
schedules them. Time a member is held becomes slip: its clock falls behind K x wall time and
never catches up in a burst (``bound`` gives the largest allowed position; the member's clock
turns the excess into slip). Vehicles bound only stations and stations only vehicles, so a
fleet with no station (a user's own ground station) runs free, as without lockstep.

A member counts as live while its slot is claimed, its process exists and is not stopped
(SIGSTOP), and it published within :data:`STALE_S` wall seconds. One that a reader has seen
stopped or stale stays excluded for that reader until it is back within the lead (a resumed
vehicle runs behind, as without lockstep, rather than freezing the others while it catches up).

The state is one small shared file (``mmap``): a header and :data:`SLOTS` slots, each written by
its one member under a sequence lock (odd while writing) and read without locks.
"""

from __future__ import annotations

import fcntl
import math
import mmap
import os
import struct
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["LEAD_S", "STALE_S", "Lockstep", "LockstepError", "VEHICLE", "STATION",
           "create_file"]

MAGIC = b"STLLOCK1"
HEADER = struct.Struct("<8sdd")  # magic, speedup K, lead L (simulated s)
SLOT = struct.Struct("<QqqddQ")  # seq, pid, role, S, stamp, pad
SLOT_SIZE = 48
HEADER_SIZE = 64
SLOTS = 64
SIZE = HEADER_SIZE + SLOTS * SLOT_SIZE

VEHICLE = 1
STATION = 2

#: the lead L: simulated seconds a member may run ahead of the slowest of the other role
LEAD_S = 0.05
#: wall seconds without a publication after which a member no longer holds the others
STALE_S = 5.0
#: wall seconds between liveness checks of the other members' processes
PROCESS_CHECK_S = 0.1


class LockstepError(RuntimeError):
    """A lockstep file that cannot be created, opened or joined (one line)."""


def create_file(speedup: float, lead: float = LEAD_S, directory: str | None = None) -> Path:
    """A new, empty lockstep file for one fleet (the caller removes it)."""
    if not (speedup > 0 and math.isfinite(speedup)) or not lead > 0:
        raise LockstepError(f"lockstep needs a positive speed-up and lead, not {speedup}, {lead}")
    if directory is None and os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK):
        directory = "/dev/shm"
    fd, name = tempfile.mkstemp(prefix="sitl_mock-lockstep-", dir=directory)
    try:
        os.write(fd, HEADER.pack(MAGIC, float(speedup), float(lead)).ljust(HEADER_SIZE, b"\0"))
        os.write(fd, b"\0" * (SIZE - HEADER_SIZE))
    finally:
        os.close(fd)
    return Path(name)


def _process_running(pid: int) -> bool:
    """``pid`` exists and is neither stopped nor a zombie (Linux /proc; elsewhere: exists)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except FileNotFoundError:
        return False
    except OSError:
        return _pid_exists(pid)
    state = stat[stat.rfind(b")") + 2:][:1]
    return state not in (b"T", b"t", b"Z", b"X")


class Lockstep:
    """One member's view of a fleet's lockstep file: :meth:`publish` its position, read the
    :meth:`bound` the others allow. Thread-safe; :meth:`close` frees the slot."""

    def __init__(self, path: str | os.PathLike, role: int) -> None:
        if role not in (VEHICLE, STATION):
            raise LockstepError(f"lockstep role must be VEHICLE or STATION, not {role!r}")
        self.path = Path(path)
        try:
            self._fd = os.open(self.path, os.O_RDWR)
        except OSError as exc:
            raise LockstepError(f"{self.path}: cannot open the lockstep file ({exc.strerror})"
                                ) from None
        try:
            if os.fstat(self._fd).st_size < SIZE:
                raise LockstepError(f"{self.path}: not a lockstep file (too short)")
            self._map = mmap.mmap(self._fd, SIZE)
            magic, self.speedup, self.lead = HEADER.unpack_from(self._map, 0)
            if magic != MAGIC:
                self._map.close()
                raise LockstepError(f"{self.path}: not a lockstep file (magic {magic!r})")
        except BaseException:
            os.close(self._fd)
            raise
        self.role = role
        self.pid = os.getpid()
        self._lock = threading.Lock()
        self._seq = 0
        self.slot = self._claim()
        self._others: list[int] = []  # slots of the other role seen live
        self._excluded: set[tuple[int, int]] = set()  # (slot, pid) seen stopped or stale
        self._checked = -math.inf
        self.closed = False
        self._mine = -math.inf  # the position this member published last

    # -- slots -------------------------------------------------------------------------------
    def _slot_offset(self, i: int) -> int:
        return HEADER_SIZE + i * SLOT_SIZE

    def _read(self, i: int) -> tuple[int, int, float, float]:
        """(pid, role, S, stamp) of slot i, consistent (sequence lock)."""
        off = self._slot_offset(i)
        for _ in range(100):
            seq, pid, role, s, stamp, _ = SLOT.unpack_from(self._map, off)
            if seq & 1:
                continue
            if struct.unpack_from("<Q", self._map, off)[0] == seq:
                return pid, role, s, stamp
        return 0, 0, math.nan, -math.inf

    def _write(self, i: int, pid: int, role: int, s: float, stamp: float) -> None:
        off = self._slot_offset(i)
        self._seq += 1
        struct.pack_into("<Q", self._map, off, self._seq)  # odd: writing
        struct.pack_into("<qqdd", self._map, off + 8, pid, role, s, stamp)
        self._seq += 1
        struct.pack_into("<Q", self._map, off, self._seq)

    def _claim(self) -> int:
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        try:
            for i in range(SLOTS):
                pid, _role, _s, _stamp = self._read(i)
                if pid == 0 or (pid != self.pid and not _pid_exists(pid)):
                    off = self._slot_offset(i)
                    self._seq = struct.unpack_from("<Q", self._map, off)[0] | 1
                    self._seq += 1  # even: a valid slot of this writer's sequence
                    self._write(i, self.pid, self.role, -math.inf, time.monotonic())
                    return i
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
        raise LockstepError(f"{self.path}: all {SLOTS} lockstep slots are taken")

    # -- the protocol ------------------------------------------------------------------------
    def publish(self, position: float) -> None:
        """This member has reached schedule position ``position`` (monotonic seconds)."""
        with self._lock:
            if not self.closed:
                self._mine = float(position)
                self._write(self.slot, self.pid, self.role, self._mine, time.monotonic())

    def bound(self, now: float | None = None) -> float:
        """The largest schedule position this member may reach now: the slowest live member of
        the other role plus the lead L / K (``inf`` when there is none)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self.closed:
                return math.inf
            recheck = now - self._checked >= PROCESS_CHECK_S
            if recheck:
                self._checked = now
                self._others = []
            lowest = math.inf
            lead = self.lead / self.speedup
            slots = range(SLOTS) if recheck else self._others
            for i in slots:
                if i == self.slot:
                    continue
                pid, role, s, stamp = self._read(i)
                if pid == 0 or role == self.role or not math.isfinite(s):
                    continue
                key = (i, pid)
                if recheck:
                    if now - stamp > STALE_S or (pid != self.pid and not _process_running(pid)):
                        self._excluded.add(key)
                        continue
                    self._others.append(i)
                if key in self._excluded:
                    if s + 2.0 * lead < self._mine:
                        continue  # resumed, still behind: runs free
                    self._excluded.discard(key)
                lowest = min(lowest, s)
            return lowest + lead

    def close(self) -> None:
        """Free the slot (the others stop waiting for this member at once)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._write(self.slot, 0, 0, -math.inf, time.monotonic())
                self._map.close()
            finally:
                os.close(self._fd)


def _pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
