"""``executor demo``: the whole product on the built-in wind-turbine scenario, in one command.

1. ``executor plan``  the built-in ``scenarios/wind_turbine.yaml`` → ``DIR/plan.mcap``;
2. ``executor dry-run`` the plan against three mock PX4 vehicles at a speedup, with one gust
   on one drone (``scenarios/faults/gust.yaml``) so the monitor replans it
   → ``DIR/flight.mcap`` (its verdict and exit code; Ctrl-C lands the mocks and ends the demo
   with 130; ``--base-port`` chooses the mocks' ports);
3. ``executor analyze`` the flight → ``DIR/plots/*.png`` and ``DIR/report.html``.

Each stage is the same code path as its own command; the demo only chains them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "demo"
HELP = "plan, dry-run (with a gust) and analyse the built-in wind-turbine mission"

GUST_VEHICLE = "uav3"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from executor.commands.fly import MAX_SPEEDUP, speedup_type
    from executor.options import port

    parser.add_argument("--out", type=Path, default=Path("stlfleet-demo"),
                        help="output directory (default: ./stlfleet-demo)")
    parser.add_argument("--speedup", type=speedup_type, default=2.0,
                        help="simulated time per wall second for the dry run (default 2, at "
                             f"most {MAX_SPEEDUP:g})")
    parser.add_argument("--scenario", default="wind_turbine",
                        help="built-in scenario name (default wind_turbine)")
    parser.add_argument("--no-gust", action="store_true", help="fly without the gust")
    parser.add_argument("--base-port", type=port, metavar="PORT",
                        help="mock ports PORT+i / PORT+40+i (default 14540.., free ones if "
                             "those are taken)")
    parser.add_argument("--no-tui", action="store_true",
                        help="events as lines (the default when stdout is not a terminal)")
    from executor.commands.fly import _foxglove_type, _gcs_url

    parser.add_argument("--foxglove", metavar="[HOST:]PORT", type=_foxglove_type,
                        default=None,
                        help="watch the dry run live in Foxglove (WebSocket on HOST:PORT, "
                             "port 0: a free one, printed)")
    parser.add_argument("--gcs", action="append", default=[], metavar="URL", type=_gcs_url,
                        help="forward the mocks' MAVLink to a ground control station, e.g. "
                             "udpout://127.0.0.1:14550 (read-only)")
    parser.add_argument("--signing-key", metavar="FILE",
                        help="fly with MAVLink 2 signing: the mocks and the executor share "
                             "this key (`executor keys new FILE`)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from executor.cli import main
    from planning.mission import MissionError, builtin_scenario

    console = Console(highlight=False)
    verbose = ["-v"] * int(getattr(args, "verbose", 0) or 0)
    try:
        scenario = builtin_scenario(args.scenario)
    except MissionError as exc:
        print(f"executor demo: error: --scenario: {' '.join(str(exc).split())}",
              file=sys.stderr)
        return 2
    if args.signing_key:
        from vehicles.signing import KeyFileError, read_key

        try:
            read_key(args.signing_key)
        except KeyFileError as exc:
            print(f"executor demo: error: --signing-key: {exc}", file=sys.stderr)
            return 2
    from executor.options import InputError, output_dir

    out: Path = args.out
    try:
        output_dir(out, "--out")
    except InputError as exc:
        print(f"executor demo: error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    plan_path, log_path = out / "plan.mcap", out / "flight.mcap"
    plots_dir, html_path = out / "plots", out / "report.html"

    console.rule("[bold]1/3 plan")
    rc = main([*verbose, "plan", str(scenario), "-o", str(plan_path)])
    if rc != 0:
        console.print(f"[red]planning failed (exit {rc})[/]")
        return rc

    console.rule("[bold]2/3 dry run against sitl_mock")
    fly_args = ["dry-run", str(plan_path), "--speedup", f"{args.speedup:g}",
                "--log", str(log_path)]
    if args.no_tui:
        fly_args.append("--no-tui")
    if args.foxglove is not None:
        host, port = args.foxglove
        fly_args += ["--foxglove", f"[{host}]:{port}" if ":" in host else f"{host}:{port}"]
    for url in args.gcs:
        fly_args += ["--gcs", url]
    if args.signing_key:
        fly_args += ["--signing-key", args.signing_key]
    if args.base_port is not None:
        fly_args += ["--base-port", str(args.base_port)]
    gust = scenario.parent / "faults" / "gust.yaml"
    if not args.no_gust and gust.exists():
        fly_args += ["--faults", f"{GUST_VEHICLE}={gust}"]
        console.print(f"a gust will hit {GUST_VEHICLE} ({gust.name})")
    rc_fly = main([*verbose, *fly_args])
    if rc_fly in (2, 130):
        console.print("[red]the dry run was refused[/]" if rc_fly == 2
                      else "[yellow]the dry run was interrupted[/]")
        return rc_fly

    console.rule("[bold]3/3 analyse the flight")
    if not log_path.exists():
        console.print("[red]no flight log was written[/]")
        return rc_fly or 1
    rc_analyze = main([*verbose, "analyze", str(log_path), "--plots", str(plots_dir),
                       "--html", str(html_path)])

    console.rule("[bold]results")
    console.print(f"plan:       {plan_path}")
    console.print(f"flight log: {log_path}  (open in Foxglove)")
    console.print(f"plots:      {plots_dir}/")
    console.print(f"report:     {html_path}")
    return rc_fly or rc_analyze
