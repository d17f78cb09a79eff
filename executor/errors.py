"""Exit codes and the one bad-input error every layer of the executor raises.

The README's contract: exit 2 (:data:`EXIT_BAD_INPUT`) and one line naming the file or option
and the problem. Lower layers (bus, live view, analysis, flight) raise :class:`InputError`;
the CLI turns it into that line. Nothing here imports the CLI.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class InputError(ValueError):
    """Bad input; ``str()`` is one line naming the file or option and the problem."""


def one_line(text: object) -> str:
    """``text`` (an exception, a message) on one line: whitespace runs become one space."""
    return " ".join(str(text).split()) or type(text).__name__
