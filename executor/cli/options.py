"""Checked command-line values and paths, shared by every ``executor`` subcommand.

The README's contract for bad input: exit 2 and one line naming the option (or file) and the
problem, *before* any long work starts. The ``argparse`` types here (``type=finite_float`` …)
raise :class:`argparse.ArgumentTypeError`, which argparse reports as one line naming the option;
the path checks (:mod:`executor.files`) raise :class:`executor.errors.InputError` (one line,
``str()`` names the path and the option), which a command turns into ``stderr`` + exit 2
(:data:`EXIT_BAD_INPUT`). Both are re-exported here for the commands.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from executor.errors import (  # noqa: F401 - re-exported for the commands
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    InputError,
    one_line,
)
from executor.files import (  # noqa: F401 - re-exported for the commands
    atomic_output,
    check_free_space,
    input_file,
    output_dir,
    output_file,
    read_input_file,
)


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


# ---- one line per message -----------------------------------------------------------------------


def error_line(prog: str | None, message: object) -> str:
    """The one form of every error line of the CLI: ``executor fly: error: --connect: …``
    (without ``prog``: ``error: …``)."""
    text = one_line(message)
    return f"{prog}: error: {text}" if prog else f"error: {text}"


def report_bad_input(message: object, prog: str | None = None) -> int:
    """Print ``message`` as one line on stderr (``PROG: error: message``) and return
    :data:`EXIT_BAD_INPUT`: ``return report_bad_input(exc, "executor fly")``."""
    import sys

    print(error_line(prog, message), file=sys.stderr, flush=True)
    return EXIT_BAD_INPUT


def verbosity(args: argparse.Namespace) -> int:
    """How many ``-v``/``--verbose`` were given (before or after the subcommand): 0 quiet
    (no solver banners), 1 solver output and info logging, 2 debug."""
    return int(getattr(args, "verbose", 0) or 0)


class ArgumentParser(argparse.ArgumentParser):
    """An ``argparse`` parser whose errors are one line on stderr and exit 2, without the usage
    block: ``executor plan: --stop-at: 'x' is not a number``. Subparsers made with
    ``add_subparsers`` are of this class too."""

    def error(self, message: str) -> None:  # type: ignore[override]
        text = one_line(message)
        if text.startswith("argument "):  # "argument -o/--output: ..." -> "-o/--output: ..."
            text = text[len("argument "):]
        if text.endswith("expected one argument"):
            text += " (for a value that starts with '-', write OPTION=VALUE)"
        self.exit(EXIT_BAD_INPUT, error_line(self.prog, text) + "\n")


# ---- numbers ------------------------------------------------------------------------------------


def int_in(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: a decimal integer in [lo, hi]."""

    def check(text: str) -> int:
        try:
            value = int(str(text).strip(), 10)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if lo is not None and value < lo:
            raise argparse.ArgumentTypeError(f"{text} must be >= {lo}")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"{text} must be <= {hi}")
        return value

    check.__name__ = "integer"
    return check


positive_int = int_in(1)
nonnegative_int = int_in(0)
MAX_SPEEDUP = 100.0
speedup = float_in(0.0, MAX_SPEEDUP, lo_open=True)
"""Simulation speed-up K: 0 < K <= 100 (1e308 would overflow the mocks' clocks)."""


def check_port_block(base: int, span: int, option: str = "--base-port") -> None:
    """Ports ``base`` … ``base + span - 1`` must all be valid (1024–65535: no privileged ports);
    raises :class:`InputError` ``--base-port: 65530 + 48 ports passes 65535``."""
    if base < 1024:
        raise InputError(f"{option}: {base} is a privileged port (below 1024)")
    if base + span - 1 > 65535:
        raise InputError(f"{option}: {base} + {span} ports goes past 65535")


# ---- KEY=VALUE, vehicles ---------------------------------------------------------------------

VEHICLE_ID_RE = r"[A-Za-z0-9_-]{1,32}"  # planning.mission.VEHICLE_ID_PATTERN


def key_value(text: str) -> tuple[str, str]:
    """An argparse type: ``KEY=VALUE`` (KEY not empty, VALUE may be empty and contain '=')."""
    key, sep, value = str(text).partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, not {text!r}")
    return key.strip(), value


def key_values(items: list[str] | list[tuple[str, str]], option: str, *,
               keys: list[str] | tuple[str, ...] | None = None,
               value: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """``KEY=VALUE`` items (strings or :func:`key_value` pairs) as a dict; ``keys`` the allowed
    keys, ``value`` a converter (e.g. :data:`finite_float`). Raises :class:`InputError`
    ``--param: MPC_XY_P=x: 'x' is not a number`` / ``unknown key`` / ``given twice``."""
    out: dict[str, Any] = {}
    for item in items:
        try:
            key, raw = item if isinstance(item, tuple) else key_value(item)
        except argparse.ArgumentTypeError as exc:
            raise InputError(f"{option}: {exc}") from None
        shown = f"{key}={raw}"
        if keys is not None and key not in keys:
            raise InputError(f"{option}: {shown}: unknown {key!r} (known: {', '.join(keys)})")
        if key in out:
            raise InputError(f"{option}: {key} given twice")
        if value is not None:
            try:
                out[key] = value(raw)
            except (argparse.ArgumentTypeError, ValueError, TypeError) as exc:
                raise InputError(f"{option}: {shown}: {one_line(exc)}") from None
        else:
            out[key] = raw
    return out


def vehicle_id(text: str) -> str:
    """An argparse type: a vehicle id (1–32 letters, digits, ``_``, ``-``: a bus key chunk)."""
    import re

    if not re.fullmatch(VEHICLE_ID_RE, str(text)):
        raise argparse.ArgumentTypeError(f"{text!r} is not a vehicle id (1-32 letters, digits, "
                                         "'_' or '-')")
    return str(text)


def vehicle_url(text: str) -> str:
    """An argparse type: a vehicle link URL, checked as a mission's ``url`` is
    (:func:`planning.mission.validate_vehicle_url`: scheme, host, port) without opening it."""
    from planning.mission import validate_vehicle_url

    try:
        return validate_vehicle_url(str(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(one_line(exc)) from None


def vehicle_link(text: str) -> tuple[str, str]:
    """An argparse type for ``--connect ID=URL``: (vehicle id, checked URL)."""
    vid, sep, url = str(text).partition("=")
    if not sep or not vid or not url:
        raise argparse.ArgumentTypeError(f"expected ID=URL, not {text!r}")
    return vehicle_id(vid.strip()), vehicle_url(url.strip())


def per_vehicle(text: str) -> tuple[str | None, str]:
    """An argparse type for ``[ID=]VALUE`` options (``--faults uav3=gust.yaml``,
    ``--signing-key uav1=uav1.key``): (vehicle id or None for every vehicle, value). The part
    before the first ``=`` is an id only if it looks like one; write ``./a=b.yaml`` for a file
    whose name has a ``=``."""
    import re

    head, sep, tail = str(text).partition("=")
    if sep and re.fullmatch(VEHICLE_ID_RE, head):
        if not tail:
            raise argparse.ArgumentTypeError(f"{text!r}: nothing after {head}=")
        return head, tail
    if not text:
        raise argparse.ArgumentTypeError("empty value")
    return None, str(text)


def vehicle_options(items: list[tuple[str | None, Any]], known: list[str] | tuple[str, ...],
                    option: str) -> dict[str, Any]:
    """Pairs from :func:`vehicle_link` / :func:`per_vehicle` as {vehicle id: value} (``"*"``
    for a value without id), checked against the ``known`` vehicle ids; raises
    :class:`InputError` ``--connect: unknown vehicle 'uav9' (the plan has uav1, uav2)`` or
    ``--connect: uav1 given twice``."""
    out: dict[str, Any] = {}
    for vid, value in items:
        key = "*" if vid is None else vid
        if vid is not None and vid not in known:
            raise InputError(f"{option}: unknown vehicle {vid!r} (the plan has "
                             f"{', '.join(known)})")
        if key in out:
            raise InputError(f"{option}: {'a value for every vehicle' if key == '*' else key} "
                             "given twice")
        out[key] = value
    return out


# ---- files -----------------------------------------------------------------------------------


def _as_type(check: Callable[..., Path], *extra: Any) -> Callable[[str], Path]:
    def convert(text: str) -> Path:
        try:
            return check(text, *extra)
        except InputError as exc:
            # argparse names the option; keep "PATH: problem" without the repeated name
            raise argparse.ArgumentTypeError(str(exc).replace(": option: ", ": ", 1)) from None

    convert.__name__ = "path"
    return convert


def readable_file(max_bytes: int | None = None) -> Callable[[str], Path]:
    """An argparse type factory: ``type=readable_file()`` checks :func:`input_file` at parse
    time (``executor analyze: file: x.mcap: is a directory, not a file``)."""
    return _as_type(lambda text: input_file(text, "option", max_bytes))


writable_file = _as_type(lambda text: output_file(text, "option"))
"""An argparse type: :func:`output_file` (overwrite allowed) checked at parse time."""
new_file = _as_type(lambda text: output_file(text, "option", overwrite=False))
"""An argparse type: :func:`output_file` that must not exist yet."""
writable_dir = _as_type(lambda text: output_dir(text, "option"))
"""An argparse type: :func:`output_dir` checked at parse time."""


@contextlib.contextmanager
def native_stdout_silenced(enabled: bool = True) -> Iterator[None]:
    """Send what native libraries write to file descriptor 1 (the HiGHS banner, IPOPT's
    header) to /dev/null while Python's own ``sys.stdout`` (rich included) keeps printing to
    the real standard output. ``enabled=False`` (e.g. ``--verbose``) changes nothing."""
    import sys

    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    python_out = open(os.dup(saved), "w", buffering=1,  # noqa: SIM115 - closed below
                      encoding=getattr(sys.stdout, "encoding", None) or "utf-8",
                      errors="replace")
    previous = sys.stdout
    sys.stdout = python_out
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.close(null)
    try:
        yield
    finally:
        with contextlib.suppress(Exception):
            python_out.flush()
        os.dup2(saved, 1)
        os.close(saved)
        sys.stdout = previous
        python_out.close()
