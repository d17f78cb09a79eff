"""``executor schema``: the JSON Schema of mission files, for editors (YAML language server).

Generated from the same pydantic models that validate a mission (:mod:`planning.mission.doc`);
docs/mission.md is the readable form. ``-o FILE`` writes it atomically instead of printing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "schema"
HELP = "print the JSON Schema of mission files (for editors)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", type=Path, metavar="FILE",
                        help="write the schema to FILE instead of printing it")


def run(args: argparse.Namespace) -> int:
    from executor.cli.options import EXIT_OK, output_file
    from planning.files import atomic_write
    from planning.mission.doc import schema_text

    text = schema_text()
    if args.output is None:
        sys.stdout.write(text)
        return EXIT_OK
    target = output_file(args.output, "--output")  # InputError: one line, exit 2
    try:
        atomic_write(target, text)
    except OSError as exc:
        from executor.cli.options import InputError

        raise InputError(f"{target}: --output: cannot write: {exc.strerror or exc}") from None
    from rich.console import Console

    Console(stderr=True).print(f"schema: {target}", highlight=False)
    return EXIT_OK
