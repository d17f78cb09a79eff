"""The ``executor`` command line: one subcommand per module in :mod:`executor.cli.commands`.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``. Modules are discovered, so adding a command never edits this file.
Heavy imports (CasADi, pymavlink, zenoh) happen inside ``run`` so ``executor --help`` is fast.

What every command gets from here:

* one-line argument errors and exit 2 (:class:`executor.cli.options.ArgumentParser`):
  ``executor plan: error: --stop-at: 'x' is not a number`` — no usage block; every error
  line of every command has that one form (:func:`executor.cli.options.error_line`);
* ``-v``/``--verbose`` before or after the subcommand (``executor -v plan …`` and
  ``executor plan -v …`` add up); commands read ``args.verbose`` (an int, see
  :func:`executor.cli.options.verbosity`): 0 keeps solver banners and info logging off;
* logging configured once (:func:`setup_logging`): one handler on the root logger writing to
  the *current* ``sys.stderr`` (so a rich ``Live`` view, which redirects it, stays intact),
  each distinct warning printed once as ``warning: text`` (no date, logger or source
  location: those come with ``-v``), and the flight's events — which the live view or the
  plain reporter already shows — not echoed a second time through logging unless ``-v``;
* :class:`executor.cli.options.InputError` escaping a command becomes one line and exit 2; a
  closed stdout (``| head``) ends quietly; Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys
from collections.abc import Sequence

from executor.cli import commands
from executor.cli.options import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    ArgumentParser,
    InputError,
    report_bad_input,
)

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "build_parser", "main", "setup_logging"]

HANDLER_NAME = "stlfleet-cli"
FLIGHT_EVENT_ATTR = "stlfleet_event"  # extra={FLIGHT_EVENT_ATTR: True}: shown to the user already


def _command_modules() -> list:
    modules = []
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"executor.cli.commands.{info.name}")
        if hasattr(module, "NAME") and hasattr(module, "run"):
            modules.append(module)
    return modules


VERBOSE_HELP = "more output: solver banners and info logging (twice: debug)"


def _version() -> str:
    """The installed stlfleet's version (pyproject), or ``unknown`` from a bare checkout."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("stlfleet")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _chosen_command(argv: Sequence[str], names: set[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is not a top-level option)."""
    for word in argv:
        if word in ("-v", "--verbose") or (word.startswith("-v") and set(word[1:]) == {"v"}):
            continue
        return word if word in names else None
    return None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The whole command line; given ``argv``, only the chosen subcommand's arguments are built
    (the others' ``add_arguments`` may import heavy modules: not for a command not run)."""
    parser = ArgumentParser(
        prog="executor",
        description="stlfleet: plan, fly, monitor and replan multi-drone inspection missions.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help=VERBOSE_HELP)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = _command_modules()
    chosen = None if argv is None else _chosen_command(argv, {m.NAME for m in modules})
    for module in modules:
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        if argv is not None and module.NAME != chosen:
            continue  # listed in `executor --help`; its options are built when it is chosen
        module.add_arguments(p)
        try:  # a command that defines its own -v/--verbose keeps it
            p.add_argument("-v", "--verbose", action="count", default=0, dest="_sub_verbose",
                           help=VERBOSE_HELP)
        except argparse.ArgumentError:
            pass
        p.set_defaults(_run=module.run)
    return parser


class _CurrentStderrHandler(logging.StreamHandler):
    """A StreamHandler on whatever ``sys.stderr`` is when a record is emitted."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self):  # noqa: ANN201
        return sys.stderr

    @stream.setter
    def stream(self, value: object) -> None:  # StreamHandler.__init__/setStream assign it
        pass


class _OncePerMessage(logging.Filter):
    """Warnings and errors: each distinct (logger, level, text) once per process."""

    def __init__(self, limit: int = 10_000) -> None:
        super().__init__()
        self.seen: set[tuple[str, int, str]] = set()
        self.limit = limit

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        key = (record.name, record.levelno, record.getMessage())
        if key in self.seen:
            return False
        if len(self.seen) < self.limit:
            self.seen.add(key)
        return True


class _NotAFlightEvent(logging.Filter):
    """Drop records that only mirror a flight event (the TUI or the plain reporter prints the
    event itself, and the flight log stores it): records marked ``extra={"stlfleet_event":
    True}``, and ``executor.flight.flight``'s ``log.warning("%s", event_text)`` mirror."""

    def filter(self, record: logging.LogRecord) -> bool:
        if getattr(record, FLIGHT_EVENT_ATTR, False):
            return False
        return not (record.name == "executor.flight.flight" and record.msg == "%s")


class _UserFormatter(logging.Formatter):
    """What a user reads (no ``-v``): ``warning: bus: …`` — no date, no logger name, no
    source location, an exception as one line (its traceback with ``-v``)."""

    def format(self, record: logging.LogRecord) -> str:
        text = " ".join(record.getMessage().split())
        if record.exc_info and record.exc_info[1] is not None:
            exc = record.exc_info[1]
            text += f" ({type(exc).__name__}: {' '.join(str(exc).split())})"
        return f"{record.levelname.lower()}: {text}"


class _NotLibraryChatter(logging.Filter):
    """Without ``-v``, the Foxglove server's own log (a client that fails the WebSocket
    handshake, a client leaving) stays out of the flight's output; the live view reports
    what matters itself."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.name == "foxglove" or record.name.startswith("foxglove."))


def setup_logging(verbose: int = 0) -> logging.Handler:
    """Configure logging once per process (calling it again only updates the level): warnings
    by default, info with ``-v``, debug with ``-vv``. Returns the handler."""
    level = logging.WARNING - 10 * min(max(verbose, 0), 2)
    root = logging.getLogger()
    handler = next((h for h in root.handlers if h.get_name() == HANDLER_NAME), None)
    if handler is None:
        handler = _CurrentStderrHandler()
        handler.set_name(HANDLER_NAME)
        handler.addFilter(_OncePerMessage())
        root.addHandler(handler)
        logging.captureWarnings(True)  # warnings.warn → logging, through the same filters
    for f in list(handler.filters):
        if isinstance(f, _NotAFlightEvent | _NotLibraryChatter):
            handler.removeFilter(f)
    if verbose <= 0:
        handler.addFilter(_NotAFlightEvent())
        handler.addFilter(_NotLibraryChatter())
        handler.setFormatter(_UserFormatter())
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root.setLevel(level)
    return handler


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args, extra = parser.parse_known_args(argv)  # bad arguments: one line, SystemExit(2)
    if extra:  # name the subcommand whose arguments they were meant to be
        prog = f"{parser.prog} {args.command}" if getattr(args, "command", None) else parser.prog
        parser.exit(EXIT_BAD_INPUT, f"{prog}: error: unrecognized arguments: {' '.join(extra)}\n")
    args.verbose = int(getattr(args, "verbose", 0) or 0) + int(
        getattr(args, "_sub_verbose", 0) or 0)
    setup_logging(args.verbose)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except InputError as exc:
        return report_bad_input(exc, f"executor {args.command}")
    except BrokenPipeError:  # stdout closed by the reader (e.g. `| head`): stop quietly
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
