"""``executor analyze FLIGHT.mcap``: the STL verdict of a flown (or planned) mission.

The verdict (first line, and ``"verdict"`` in ``--json``) is SATISFIED, VIOLATED, TRUNCATED
(the log ends before the mission's horizon: judged on the part flown) or INTERRUPTED (the
operator interrupted the mission at t = …: evaluated up to that time; what came after is the
landing the interrupt asked for), worded as :mod:`executor.analysis.verdict` words it after a
flight.

Exit codes (README, contract K6): 0 satisfied; 1 not satisfied — violated, truncated or
interrupted (as :func:`executor.analysis.verdict.exit_code` treats a flight with no satisfied
verdict;
``fly`` itself exits 130 after an interrupt, but the log of an interrupted flight is a mission
not flown to its end); 2 bad input — a file that is not a flight log or plan, a log whose time
runs backwards, or an output path that cannot be written (checked before any work:
``--plots`` must be a folder that exists or can be created, ``--html`` a file in an existing
folder); 130 when ``analyze`` itself is interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

NAME = "analyze"
HELP = "report how well a flight log (or a plan) satisfied the mission's specification"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="flight log (flight-*.mcap) or plan.mcap")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead")
    parser.add_argument("--plots", type=Path, metavar="DIR",
                        help="write PNG figures to DIR (created if missing)")
    parser.add_argument("--html", type=Path, metavar="FILE",
                        help="write a self-contained HTML report (figures inlined)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from executor.cli.options import (
        EXIT_BAD_INPUT,
        EXIT_FAILED,
        EXIT_OK,
        InputError,
        error_line,
        output_dir,
    )
    from executor.cli.options import output_file as check_output_file

    err = Console(stderr=True)

    def fail(message: str) -> int:
        err.print(error_line("executor analyze", message), soft_wrap=True, highlight=False,
                  markup=False)
        return EXIT_BAD_INPUT

    try:  # every output path before any work
        if args.plots is not None:
            output_dir(args.plots, "--plots")
        if args.html is not None:
            check_output_file(args.html, "--html")
    except InputError as exc:
        return fail(str(exc))
    from executor.files import mcap_input

    try:  # the input, before the analysis and its plotting libraries are imported
        mcap_input(args.file, "flight log or plan")
    except InputError as exc:
        return fail(str(exc))
    from executor.analysis.analysis import AnalysisError, analyze_file
    from executor.analysis.report import print_report, write_html, write_plots

    try:
        analysis = analyze_file(args.file)
    except AnalysisError as exc:
        return fail(str(exc))
    figures: list[Path] = []
    try:
        if args.plots:
            figures = write_plots(analysis, args.plots)
        if args.html:
            if figures:
                write_html(analysis, args.html, figures)
            else:  # figures only inlined: nothing but the page is left next to it
                with tempfile.TemporaryDirectory(prefix="stlfleet-report-") as tmp:
                    write_html(analysis, args.html, write_plots(analysis, Path(tmp)))
    except OSError as exc:  # the disk filled up, the folder vanished...
        return fail(f"{exc.filename or args.plots or args.html}: cannot write: "
                    f"{exc.strerror or exc}")
    if args.json:
        payload = analysis.to_json()
        payload["plots"] = [str(p) for p in figures]
        if args.html:
            payload["html"] = str(args.html)
        json.dump(payload, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        console = Console()
        print_report(analysis, console)
        if figures:
            console.print(f"figures: {figures[0].parent}/ ({len(figures)} PNG)")
        if args.html:
            console.print(f"report: {args.html}")
    return EXIT_OK if analysis.satisfied and analysis.measured else EXIT_FAILED
