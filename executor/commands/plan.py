"""``executor plan MISSION.yaml -o plan.mcap``: MILP → STL optimisation → plan file.

Exit codes: 0 a satisfying plan was written; 1 the plan is infeasible (exact robustness <= 0 or
a limit broken: nothing is written unless ``--force``, which writes it marked infeasible);
2 bad input (the MissionError line on stderr).

Weights: ``--weighted`` solves eq. 6 with the mission's ``weights``; ``--unweighted`` solves
eq. 5. With neither flag a mission that has weights is planned "auto": eq. 5 first (robustness
in metres, the paper's main problem), and only if that plan fails, eq. 6 with the weights too,
keeping the better plan by exact robustness (paper §4.4: weights resolve conflicting tasks).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

NAME = "plan"
HELP = "plan trajectories for every drone that satisfy the mission's STL formula"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", type=Path, help="mission YAML file")
    parser.add_argument("-o", "--output", type=Path, default=Path("plan.mcap"),
                        help="plan file to write (default plan.mcap)")
    parser.add_argument("--init", choices=("milp", "straight", "hover"), default="milp",
                        help="initial guess: MILP routes (default) or a generic seed (§5.2)")
    weights = parser.add_mutually_exclusive_group()
    weights.add_argument("--weighted", dest="weighted", action="store_const", const=True,
                         default=None, help="maximise the weighted robustness (eq. 6)")
    weights.add_argument("--unweighted", dest="weighted", action="store_const", const=False,
                         help="maximise the plain smooth robustness (eq. 5)")
    parser.add_argument("--force", action="store_true",
                        help="write the plan even if it is infeasible (marked infeasible)")
    parser.add_argument("--stop-at", type=float, default=None, metavar="RHO",
                        help="stop IPOPT once the exact robustness reaches RHO")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _summary(plan: Any) -> dict[str, Any]:
    stats = plan.stats
    order = {vid: [] for vid in plan.trajectories}
    for vid, visits in plan.assignment.items():
        for visit in visits:
            if not order[vid] or order[vid][-1] != visit.task_id:
                order[vid].append(visit.task_id)
    limits = stats.get("limits", {})
    return {
        "feasible": plan.feasible,
        "robustness": plan.robustness,
        "weighted": plan.weighted,
        "specs": plan.specs,
        "failing_specs": stats.get("failing_specs", []),
        "assignment": order,
        "milp_assignment": stats.get("milp_assignment"),
        "times_s": stats.get("times_s", {}),
        "iterations": stats.get("iterations"),
        "smooth_robustness": stats.get("smooth_robustness"),
        "ipopt_status": stats.get("ipopt_status"),
        "max_speed": {vid: c["max_speed"] for vid, c in limits.items()},
        "max_accel": {vid: c["max_accel"] for vid, c in limits.items()},
        "limits_ok": {vid: c["velocity_ok"] and c["acceleration_ok"]
                      for vid, c in limits.items()},
    }


def _print_tables(console: Any, plan: Any, summary: dict[str, Any], output: Path | None) -> None:
    from rich.table import Table

    mission = plan.mission
    routes = Table(title="Assignment (from the optimised trajectories)")
    for col in ("drone", "tasks (dwell/sweep start s)", "max |v| x,y,z", "max |a| x,y,z"):
        routes.add_column(col)
    for vid in plan.trajectories:
        visits = plan.assignment.get(vid, [])
        tasks = ", ".join(f"{v.side_id or v.task_id}@{v.start:.2f}" for v in visits) or "—"
        vmax = summary["max_speed"][vid]
        amax = summary["max_accel"][vid]
        lim = mission.vehicle(vid).limits
        vel_lim = " ".join(f"{x:g}" for x in lim.velocity.hi)
        acc_lim = " ".join(f"{x:g}" for x in lim.acceleration.hi)
        vel = " ".join(f"{x:.2f}" for x in vmax) + f" (≤{vel_lim})"
        acc = " ".join(f"{x:.2f}" for x in amax) + f" (≤{acc_lim})"
        routes.add_row(vid, tasks, vel, acc)
    console.print(routes)
    specs = Table(title="Exact robustness per sub-specification")
    specs.add_column("spec")
    specs.add_column("ρ", justify="right")
    for name, value in plan.specs.items():
        style = "green" if value > 0 else "bold red"
        specs.add_row(name, f"[{style}]{value:+.3f}[/]")
    console.print(specs)
    times = summary["times_s"]
    console.print(
        f"MILP {times.get('milp', 0):.2f} s · build {times.get('build', 0):.2f} s · solve "
        f"{times.get('solve', 0):.2f} s ({summary['iterations']} it., {summary['ipopt_status']})"
        f" · total {times.get('total', 0):.2f} s")
    verdict = "[bold green]SATISFIED[/]" if plan.feasible else "[bold red]INFEASIBLE[/]"
    console.print(f"{verdict}  exact ρ = {plan.robustness:+.3f} (ζ = {mission.planner.margin}),"
                  f" smooth ρ̃ = {summary['smooth_robustness']:+.3f}"
                  + (f"; failing: {', '.join(summary['failing_specs'])}"
                     if summary["failing_specs"] else ""))
    if output is not None:
        console.print(f"wrote {output}" + ("" if plan.feasible else " (marked infeasible)"))


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from planning.assignment import AssignmentError
    from planning.mission import MissionError, load_mission

    err = Console(stderr=True)
    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    from planning.optimizer import OptimizerOptions, plan_mission
    from planning.plan_io import write_plan

    weighted = args.weighted
    if weighted is True and mission.weights is None:
        print(f"{args.mission}: weights: --weighted needs a 'weights' section", file=sys.stderr)
        return 2
    if weighted is None and mission.weights is None:
        weighted = False
    options = OptimizerOptions(stop_at_exact=args.stop_at)
    console = Console(stderr=True) if args.json else Console()
    status = console.status("planning…") if not args.json else None
    state = {"best": float("-inf")}

    def progress(stage: str, info: dict[str, Any]) -> None:
        if status is None:
            return
        if stage == "milp":
            status.update("MILP task assignment (HiGHS)…")
        elif stage == "milp_done":
            a = info["assignment"]
            console.log(f"MILP {info['time']:.2f} s: " + "; ".join(
                f"{vid}: {' '.join(ids) or '—'}" for vid, ids in a.task_order().items())
                + f" (makespan {a.makespan:.1f} s)")
        elif stage == "build":
            status.update("building the NLP (CasADi)…")
        elif stage == "solve":
            console.log(f"NLP: {info['n_x']} variables, {info['n_g']} constraints, built in "
                        f"{info['build_time']:.2f} s")
            status.update("IPOPT…")
        elif stage == "iteration":
            state["best"] = max(state["best"], info["smooth"])
            status.update(f"IPOPT iteration {info['iteration']}: smooth ρ̃ = {info['smooth']:+.4f}"
                          f" (inf_pr {info['infeasibility']:.1e})")

    saved_stdout = None
    if args.json:  # native libraries (the HiGHS banner) must not pollute the JSON on stdout
        sys.stdout.flush()
        saved_stdout = os.dup(1)
        os.dup2(2, 1)
    try:
        if status is not None:
            status.start()
        try:
            plan = plan_mission(mission, init=args.init, weighted=weighted, options=options,
                                progress=progress)
        finally:
            if status is not None:
                status.stop()
            if saved_stdout is not None:
                sys.stdout.flush()
                os.dup2(saved_stdout, 1)
                os.close(saved_stdout)
    except (AssignmentError, ValueError) as exc:
        print(f"{args.mission}: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    written = None
    if plan.feasible or args.force:
        written = write_plan(plan, args.output)
    summary = _summary(plan)
    summary["output"] = str(written) if written else None
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        _print_tables(console, plan, summary, written)
        if not plan.feasible and not args.force:
            err.print("plan is infeasible; not written (use --force to write it anyway)")
    return 0 if plan.feasible else 1
