"""``executor demo``: the whole product on the built-in wind-turbine scenario, in one command.

1. ``executor plan``  the built-in ``scenarios/wind_turbine.yaml`` → ``DIR/plan.mcap``;
2. ``executor dry-run`` the plan against three mock PX4 vehicles at a speedup, with one gust
   on one drone (``DIR/gust.yaml``, placed from the plan between two of its tasks) so the
   monitor replans it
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
# s of simulated time from arming to mission time 0 on the PX4 mock (offboard entry, the
# PX4 takeoff ramp, the transit, the averaged arrival gate): where the gust's arming clock
# puts mission time 0
ARMING_TO_MISSION = 11.3
GUST_MAGNITUDE = 7.0  # m/s: pushes a PX4-like airframe (drag 1 /s) > η = 1 m off its plan
# the mocks fly PX4 SIH's quadrotor (linear drag SIH_KDV 1.0 /s): the drag feed-forward's
# starting value for a vehicle whose mission entry gives none (estimated on in flight)
MOCK_DRAG = 1.0
GUST_DURATION = 1.5  # s


def gust_time(plan: object, vehicle: str = GUST_VEHICLE) -> tuple[float, float] | None:
    """(mission time, bearing ° clockwise from north) of a gust on ``vehicle``: in the middle
    of the longest flight between two of its tasks, pushing it along its path (the monitor
    replans it alone and it rejoins its plan for the next task); None without two tasks."""
    import math

    import numpy as np

    visits = sorted(plan.assignment.get(vehicle, []), key=lambda v: v.start)  # type: ignore
    gaps = [(b.start - a.end, a.end, b.start) for a, b in zip(visits, visits[1:], strict=False)]
    if not gaps:
        return None
    _length, t0, t1 = max(gaps)
    mid = 0.5 * (t0 + t1)
    traj = plan.trajectories[vehicle]  # type: ignore
    v = np.array([np.interp(mid, traj.t, traj.v[:, j]) for j in range(2)])
    bearing = math.degrees(math.atan2(v[0], v[1])) % 360.0 if np.linalg.norm(v) > 1e-3 \
        else 270.0
    return max(0.0, mid - 0.5 * GUST_DURATION), bearing


def write_gust(plan_path: Path, path: Path) -> tuple[Path, float] | None:
    """A sitl_mock faults file with one 1-cosine gust on :data:`GUST_VEHICLE` placed from the
    plan (:func:`gust_time`), on the mock's arming clock; (path, mission time) or None."""
    from planning.plan_io import read_plan

    placed = gust_time(read_plan(plan_path))
    if placed is None:
        return None
    t, bearing = placed
    path.write_text(
        "# executor demo: one 1-cosine gust on " + GUST_VEHICLE + f" at mission time {t:.2f} s"
        f" (arming + {ARMING_TO_MISSION:g} s), along its path between two tasks\n"
        "clock: arming\nevents:\n"
        f"  - {{at: {ARMING_TO_MISSION + t:.2f}, kind: gust, bearing_deg: {bearing:.1f}, "
        f"magnitude: {GUST_MAGNITUDE:g}, duration: {GUST_DURATION:g}}}\n")
    return path, t


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from executor.cli.commands.fly import MAX_SPEEDUP, SUSTAINED, speedup_type
    from executor.cli.options import port

    parser.add_argument("--out", type=Path, default=Path("stlfleet-demo"),
                        help="output directory (default: ./stlfleet-demo)")
    parser.add_argument("--speedup", type=speedup_type, default=2.0,
                        help="simulated time per wall second for the dry run (default 2, at "
                             f"most {MAX_SPEEDUP:g}; {SUSTAINED})")
    parser.add_argument("--scenario", default="wind_turbine",
                        help="built-in scenario name (default wind_turbine)")
    parser.add_argument("--no-gust", action="store_true", help="fly without the gust")
    parser.add_argument("--base-port", type=port, metavar="PORT",
                        help="mock ports PORT+i / PORT+40+i (default 14540.., free ones if "
                             "those are taken)")
    parser.add_argument("--no-tui", action="store_true",
                        help="events as lines (the default when stdout is not a terminal)")
    from executor.cli.commands.fly import _foxglove_type, _gcs_url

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
    """Plan, dry-run and analyse in sequence. One function, since it is the demo's script:
    each stage is the same ``main([...])`` a user would type, in the order they run."""
    from rich.console import Console

    from executor.cli.main import main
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
    from executor.cli.options import InputError, error_line, output_dir

    out: Path = args.out
    try:
        output_dir(out, "--out")
    except InputError as exc:
        print(f"executor demo: error: {exc}", file=sys.stderr)
        return 2
    plan_path, log_path = out / "plan.mcap", out / "flight.mcap"
    plots_dir, html_path = out / "plots", out / "report.html"
    previous = [p.name for p in (plan_path, log_path, plots_dir, html_path) if p.exists()]
    try:  # /sys, /proc and the like pass the folder checks and refuse the write itself
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".stlfleet-demo-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        print(error_line("executor demo", f"{out}: --out: cannot write there: "
                                          f"{exc.strerror or exc}"), file=sys.stderr)
        return 2
    if previous:
        console.print(f"[yellow]{out}/ holds a previous demo: its {', '.join(previous)} will "
                      "be overwritten[/] (--out DIR for another folder)")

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
    fly_args += ["--drag-feedforward", f"{MOCK_DRAG:g}"]  # only where the mission has none
    if args.base_port is not None:
        fly_args += ["--base-port", str(args.base_port)]
    if not args.no_gust:
        gust = write_gust(plan_path, out / "gust.yaml")
        if gust is not None:
            fly_args += ["--faults", f"{GUST_VEHICLE}={gust[0]}"]
            console.print(f"a gust will hit {GUST_VEHICLE} at t ≈ {gust[1]:.2f} s "
                          f"({gust[0].name})")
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
