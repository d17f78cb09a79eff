"""Checked command-line values and paths, shared by every ``executor`` subcommand.

The README's contract for bad input: exit 2 and one line naming the option (or file) and the
problem, *before* any long work starts. The ``argparse`` types here (``type=finite_float`` …)
raise :class:`argparse.ArgumentTypeError`, which argparse reports as one line naming the option;
the path checks raise :class:`InputError` (one line, ``str()`` names the path and the option),
which a command turns into ``stderr`` + exit 2 (:data:`EXIT_BAD_INPUT`).
"""

from __future__ import annotations

import argparse
import math
import os
import stat
from collections.abc import Callable
from pathlib import Path

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class InputError(ValueError):
    """Bad input; ``str()`` is one line naming the file or option and the problem."""


def _parse_float(text: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def float_in(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
             hi_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite float in [lo, hi] (open ends with ``lo_open``/``hi_open``)."""

    def check(text: str) -> float:
        value = _parse_float(text)
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise argparse.ArgumentTypeError(
                f"{text} must be {'>' if lo_open else '>='} {lo:g}")
        if hi is not None and (value > hi or (hi_open and value == hi)):
            raise argparse.ArgumentTypeError(
                f"{text} must be {'<' if hi_open else '<='} {hi:g}")
        return value

    check.__name__ = "number"  # argparse names the type in some messages
    return check


finite_float = float_in()
positive_float = float_in(0.0, lo_open=True)
nonnegative_float = float_in(0.0)
percent = float_in(0.0, 100.0)


def port(text: str) -> int:
    """An argparse type: a UDP/TCP port number 1–65535."""
    try:
        value = int(text, 10)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{text} is not a port number (1-65535)")
    return value


def input_file(path: str | os.PathLike[str], what: str = "input",
               max_bytes: int | None = None) -> Path:
    """``path`` as a readable *regular* file (not a directory, FIFO or device), at most
    ``max_bytes`` long; raises :class:`InputError` otherwise, without reading it."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"{p}: {what}: no such file") from None
    except OSError as exc:
        raise InputError(f"{p}: {what}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{p}: {what}: is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{p}: {what}: not a regular file")
    if not os.access(p, os.R_OK):
        raise InputError(f"{p}: {what}: not readable")
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputError(f"{p}: {what}: {st.st_size} bytes, more than the {max_bytes} allowed")
    return p


def output_file(path: str | os.PathLike[str], what: str = "output",
                overwrite: bool = True) -> Path:
    """Check, before any work, that ``path`` can be written as a file: its folder exists and is
    writable, it is not a directory (nor, unless ``overwrite``, an existing file). Creates
    nothing; raises :class:`InputError`."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: {what}: is a directory, give a file name")
    if p.exists():
        if not overwrite:
            raise InputError(f"{p}: {what}: already exists")
        if not os.access(p, os.W_OK):
            raise InputError(f"{p}: {what}: not writable")
        return p
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{p}: {what}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{p}: {what}: folder {parent} is not writable")
    return p


def output_dir(path: str | os.PathLike[str], what: str = "output folder") -> Path:
    """Check that ``path`` is a writable directory or can be created as one (its parent exists
    and is writable). Creates nothing; raises :class:`InputError`."""
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise InputError(f"{p}: {what}: exists and is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(f"{p}: {what}: not writable")
        return p
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{p}: {what}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{p}: {what}: folder {parent} is not writable")
    return p
