"""``executor analyze FLIGHT.mcap``: the STL verdict of a flown (or planned) mission."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NAME = "analyze"
HELP = "report how well a flight log (or a plan) satisfied the mission's specification"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="flight log (flight-*.mcap) or plan.mcap")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead")
    parser.add_argument("--plots", type=Path, metavar="DIR", help="write PNG figures to DIR")
    parser.add_argument("--html", type=Path, metavar="FILE",
                        help="write a self-contained HTML report (figures inlined)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from executor.analysis import AnalysisError, analyze_file
    from executor.report import print_report, write_html, write_plots

    err = Console(stderr=True)
    try:
        analysis = analyze_file(args.file)
    except AnalysisError as exc:
        err.print(f"[red]error:[/] {exc}", soft_wrap=True, highlight=False)
        return 2
    figures: list[Path] = []
    if args.plots or args.html:
        directory = args.plots or args.html.with_suffix("").with_name(
            args.html.stem + "_figures")
        figures = write_plots(analysis, directory)
    if args.html:
        write_html(analysis, args.html, figures)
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
    return 0 if analysis.satisfied else 1
