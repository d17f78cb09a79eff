"""Free loopback ports for tests: the one place tests get a port from.

The kernel picks (bind to port 0), so two test runs, or another job on the machine, never
collide. ``free_block(n)`` finds ``n`` consecutive ports free for both UDP and TCP (mock fleets
number their vehicles' ports from a base), retrying from random bases.
"""

from __future__ import annotations

import random
import socket

LO = "127.0.0.1"


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port that is free now on 127.0.0.1 (UDP by default; ``socket.SOCK_STREAM`` for TCP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((LO, 0))
        return int(s.getsockname()[1])


def _free(port: int) -> bool:
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind((LO, port))
            except OSError:
                return False
    return True


def free_block(n: int, span: int = 1, lo: int = 20000, hi: int = 32000) -> int:
    """A base port b with b … b + n·span − 1 all free (UDP and TCP), below the kernel's
    ephemeral range (32768–60999) so that no port the kernel hands out later collides."""
    rng = random.Random()
    for _ in range(500):
        base = rng.randrange(lo, hi - n * span)
        if all(_free(base + i) for i in range(n * span)):
            return base
    raise RuntimeError(f"no block of {n * span} free ports found")
