"""Busy processes beside a measurement (``--load N`` of the benches).

Each is a pure-Python spin loop in its own process (no I/O, no sleep), bounded in time, so
the measured work shares the cores with N processes that always want to run — the state of a
shared ground-station machine. Started with ``spawn`` (nothing of the parent is inherited) and
always stopped on exit.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager


def spin(seconds: float, parent: int) -> None:
    """Burn one core in Python until ``seconds`` have passed or the parent ``parent`` is gone
    (a busy process never outlives the measurement that started it)."""
    end = time.monotonic() + seconds
    x = 0
    while time.monotonic() < end and os.getppid() == parent:
        for _ in range(10_000):
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF


@contextmanager
def busy(n: int, seconds: float = 1800.0) -> Iterator[list[mp.process.BaseProcess]]:
    """``n`` busy processes for at most ``seconds`` (terminated when the block ends)."""
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=spin, args=(seconds, os.getpid()), name=f"busy-{i}", daemon=True)
             for i in range(max(0, int(n)))]
    for p in procs:
        p.start()
    try:
        yield procs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(timeout=5.0)


def main() -> int:
    """``python bench/busy.py N SECONDS``: N busy processes for SECONDS (for shell runs)."""
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 600.0
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # the block's exit stops them
    with busy(n, seconds) as procs:
        for p in procs:
            p.join()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
