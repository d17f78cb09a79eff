"""pytest plugin: the test run owns SIGINT and SIGTERM.

A flight under test installs its own SIGINT/SIGTERM handlers (the operator's Ctrl-C), which
would turn a SIGTERM or Ctrl-C meant for pytest into an "operator interrupt" of the flight
under test while pytest carried on. While this plugin is active, product code (the
``executor``, ``vehicles``, ``planning`` and ``sitl_mock`` packages) cannot replace the
handlers of those two signals in the pytest process: pytest's own behaviour stays (SIGINT
stops the run with KeyboardInterrupt, SIGTERM ends it). Tests that exercise the operator's
interrupt send the signal to a flight in its own process (``executor dry-run``), which is what
a user does.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from typing import Any

PRODUCT = ("executor", "vehicles", "planning", "sitl_mock")
GUARDED = (signal.SIGINT, signal.SIGTERM)
_real_signal: Callable[..., Any] = signal.signal
refused: list[tuple[str, int]] = []  # (module, signal) of every install refused


def _is_product(module: str) -> bool:
    return module.split(".", 1)[0] in PRODUCT


def _guarded_signal(signum: int, handler: Any) -> Any:
    caller = sys._getframe(1).f_globals.get("__name__", "")
    if signum in GUARDED and _is_product(caller):
        refused.append((caller, signum))
        return signal.getsignal(signum)
    return _real_signal(signum, handler)


def pytest_configure(config: Any) -> None:
    signal.signal = _guarded_signal


def pytest_unconfigure(config: Any) -> None:
    signal.signal = _real_signal
