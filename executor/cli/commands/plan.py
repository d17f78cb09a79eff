"""``executor plan MISSION.yaml -o plan.mcap``: MILP → STL optimisation → plan file.

Exit codes (README, contract K6): 0 a satisfying plan was written; 1 the plan is infeasible
(exact robustness <= 0 or a limit broken: nothing is written unless ``--force``, which writes it
marked infeasible); 2 bad input (one line on stderr naming the file or option), checked before
any planning: the mission file and the ``--output`` path.

Weights: ``--weighted`` solves eq. 6 with the mission's ``weights``; ``--unweighted`` solves
eq. 5. With neither flag (the default) a mission that has weights is planned "auto": eq. 5
first (robustness in metres, the paper's main problem), and only if that plan fails, eq. 6 with
the weights too, keeping the better plan by exact robustness (paper §4.4: weights resolve
conflicting tasks).

Output: a transient progress line while planning (MILP, NLP build, IPOPT iteration with the
current ρ̃ and the elapsed time; none with ``--quiet``), then the assignment, the exact ρ of
every sub-specification, the MILP's status / gap / bound and the verdict with ρ̃ next to ρ.
The solvers' own output (HiGHS log, IPOPT iterations) only with ``-v``/``--verbose``.

Solver cache: once the plan is written, the graphs of the replanning and reassignment solvers
its flights prepare are built into the on-disk solver cache (a progress line, then one line),
so that the first flight loads them instead of holding the fleet while it builds them
(``--no-solver-cache``: not).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

NAME = "plan"
PROG = f"executor {NAME}"
HELP = "plan trajectories for every drone that satisfy the mission's STL formula"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from executor.cli.options import nonnegative_float

    parser.add_argument("mission", type=Path, help="mission YAML file")
    parser.add_argument("-o", "--output", type=Path, default=Path("plan.mcap"),
                        help="plan file to write (default plan.mcap)")
    parser.add_argument("--init", choices=("milp", "straight", "hover"), default="milp",
                        help="initial guess: MILP routes (default) or a generic seed (§5.2)")
    weights = parser.add_mutually_exclusive_group()
    weights.add_argument("--weighted", dest="weighted", action="store_const", const=True,
                         default=None,
                         help="maximise the weighted robustness (eq. 6) with the mission's "
                              "weights")
    weights.add_argument("--unweighted", dest="weighted", action="store_const", const=False,
                         help="maximise the plain smooth robustness (eq. 5). Default (neither "
                              "flag): eq. 5, and eq. 6 as well only if that plan fails and the "
                              "mission has weights")
    parser.add_argument("--force", action="store_true",
                        help="write the plan even if it is infeasible (marked infeasible)")
    parser.add_argument("--stop-at", type=nonnegative_float, default=None, metavar="RHO",
                        help="stop IPOPT once the exact robustness reaches RHO (m)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--no-solver-cache", dest="solver_cache", action="store_false",
                        help="do not build the replanning solvers' graphs into the solver "
                             "cache for the plan written (the first flight of it then builds "
                             "them while it prepares)")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress line and no tables: only the verdict line and the "
                             "file written")


def _served(plan: Any) -> tuple[dict[str, list[str]], dict[str, float]]:
    """({drone: units whose sub-spec holds (exact ρ > 0), in order}, {unit: ρ} not served)."""
    served: dict[str, list[str]] = {vid: [] for vid in plan.trajectories}
    unserved: dict[str, float] = {}
    for vid, visits in plan.assignment.items():
        for visit in visits:
            unit = visit.side_id or visit.task_id
            name = f"bla.{unit}" if visit.kind == "blade" else f"tr.{unit}"
            rho = plan.specs.get(name)
            if rho is not None and rho > 0:
                if unit not in served.setdefault(vid, []):
                    served[vid].append(unit)
    for name, rho in plan.specs.items():
        category, _, unit = name.partition(".")
        if category in ("tr", "bla") and not rho > 0:
            unserved[unit] = rho
    return served, unserved


def _summary(plan: Any) -> dict[str, Any]:
    stats = plan.stats
    order: dict[str, list[str]] = {vid: [] for vid in plan.trajectories}
    for vid, visits in plan.assignment.items():
        for visit in visits:
            if not order.setdefault(vid, []) or order[vid][-1] != visit.task_id:
                order[vid].append(visit.task_id)
    served, unserved = _served(plan)
    limits = stats.get("limits", {})
    milp = stats.get("milp") or {}
    return {
        "feasible": plan.feasible,
        "robustness": plan.robustness,
        "smooth_robustness": stats.get("smooth_robustness"),
        "margin": stats.get("margin"),
        "eq5": stats.get("eq5"),
        "smoothing": stats.get("smoothing"),
        "weighted": plan.weighted,
        "specs": plan.specs,
        "failing_specs": stats.get("failing_specs", []),
        "unreachable_specs": stats.get("unreachable_specs", {}),
        # who the optimised trajectories give each task to (the closest drone, even when the
        # task is not met), and what is really served (its sub-spec's exact ρ > 0)
        "assignment": order,
        "served": served,
        "unserved": unserved,
        "milp_assignment": stats.get("milp_assignment"),
        "milp": {key: milp.get(key) for key in ("status", "objective", "bound", "gap",
                                                "gap_target", "nodes", "solve_time",
                                                "makespan", "warnings")} if milp else None,
        "times_s": stats.get("times_s", {}),
        "iterations": stats.get("iterations"),
        "ipopt_status": stats.get("ipopt_status"),
        "max_speed": {vid: c["max_speed"] for vid, c in limits.items()},
        "max_accel": {vid: c["max_accel"] for vid, c in limits.items()},
        "limits_ok": {vid: c["velocity_ok"] and c["acceleration_ok"]
                      for vid, c in limits.items()},
    }


def _fmt(value: Any, spec: str = "+.3f") -> str:
    try:
        return format(float(value), spec)
    except (TypeError, ValueError):
        return "—"


def makespan_note(makespan: float | None, horizon: float) -> str:
    """The MILP's makespan, and why it may exceed the horizon: its route times fly every leg
    from rest to rest (motion primitives, eq. 4's w_ij), an upper bound on what the NLP's
    trajectories, which fly through the tasks without stopping, need."""
    if makespan is None or not math.isfinite(makespan):
        return ""
    text = f"makespan {makespan:.1f} s"
    if makespan > horizon + 1e-6:
        text += (f", every leg from rest to rest: an upper bound; the optimised trajectories "
                 f"fly through without stopping and must fit the {horizon:g} s horizon")
    return text


def _print_tables(console: Any, plan: Any, summary: dict[str, Any], output: Path | None,
                  quiet: bool = False) -> None:
    from rich.table import Table

    mission = plan.mission
    if quiet:  # no tables: the MILP's one line and the verdict
        _print_milp_line(console, plan, summary)
        _print_verdict(console, plan, summary, output)
        return
    routes = Table(title="Assignment (from the optimised trajectories)")
    for col in ("drone", "tasks (dwell/sweep start s)", "max |v| x,y,z", "max |a| x,y,z"):
        routes.add_column(col)
    for vid in plan.trajectories:
        visits = plan.assignment.get(vid, [])
        tasks = ", ".join(
            f"{v.side_id or v.task_id}@{v.start:.2f}"
            + ("" if (v.side_id or v.task_id) in summary["served"].get(vid, []) else " ✗")
            for v in visits) or "—"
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
    _print_milp_line(console, plan, summary)
    times = summary["times_s"]
    console.print(
        f"times: MILP {times.get('milp', 0):.2f} s · build {times.get('build', 0):.2f} s · solve "
        f"{times.get('solve', 0):.2f} s ({summary['iterations']} it., {summary['ipopt_status']})"
        f" · total {times.get('total', 0):.2f} s")
    _print_verdict(console, plan, summary, output)


def _print_milp_line(console: Any, plan: Any, summary: dict[str, Any]) -> None:
    """The MILP's status, objective, bound, gap, nodes, time and makespan on one line."""
    mission = plan.mission
    times = summary["times_s"]
    milp = summary.get("milp")
    if milp:
        console.print(
            f"MILP {milp.get('status')}: objective {_fmt(milp.get('objective'), '.2f')}, bound "
            f"{_fmt(milp.get('bound'), '.2f')}, gap {_fmt(100 * (milp.get('gap') or 0), '.1f')} %"
            f" (target {_fmt(100 * (milp.get('gap_target') or 0), '.0f')} %), "
            f"{milp.get('nodes')} nodes, {times.get('milp', 0):.2f} s"
            + (f"; {makespan_note(milp.get('makespan'), mission.horizon)}"
               if milp.get("makespan") is not None else "")
            + (" (model too large for branch and bound: local-search tours, gap to the LP "
               "bound)" if milp.get("status") == "heuristic" else ""))
        if not plan.feasible:  # the rest-to-rest route times explain a missed deadline
            for warning in milp.get("warnings") or []:
                console.print(f"[yellow]MILP: {warning}[/]")


def _print_verdict(console: Any, plan: Any, summary: dict[str, Any], output: Path | None) -> None:
    mission = plan.mission
    verdict = "[bold green]SATISFIED[/]" if plan.feasible else "[bold red]INFEASIBLE[/]"
    eq5 = summary.get("eq5") or {}
    margin = mission.planner.margin
    eq5_text = ("eq. 5 ρ̃ ≥ ζ met" if eq5.get("met") else "[yellow]eq. 5 ρ̃ ≥ ζ not met[/]")
    console.print(f"{verdict}  exact ρ = {plan.robustness:+.3f}, smooth ρ̃ = "
                  f"{_fmt(summary['smooth_robustness'])} (ζ = {margin}; {eq5_text})"
                  + (f"; failing: {', '.join(summary['failing_specs'])}"
                     if summary["failing_specs"] else ""))
    if summary["unserved"]:
        console.print("not served: " + ", ".join(
            f"{u} (ρ {r:+.2f})" for u, r in summary["unserved"].items()))
    for name, why in summary.get("unreachable_specs", {}).items():
        console.print(f"[bold red]{name} cannot be met by any plan[/]: {why}")
    if output is not None:
        console.print(f"wrote {output}" + ("" if plan.feasible else " (marked infeasible)"))


class _ProgressLine:
    """A transient rich progress line fed by the optimiser's progress callback (planning never
    imports rich: it only calls back with (stage, info))."""

    def __init__(self, console: Any, enabled: bool) -> None:
        self.console = console
        self.progress = None
        self.task = None
        self.t0 = time.perf_counter()
        if enabled:
            from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

            self.progress = Progress(SpinnerColumn(), TextColumn("{task.description}"),
                                     TimeElapsedColumn(), console=console, transient=True)

    def __enter__(self) -> _ProgressLine:
        if self.progress is not None:
            self.progress.start()
            self.task = self.progress.add_task("planning…", total=None)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.progress is not None:
            self.progress.stop()

    def _say(self, text: str) -> None:
        if self.progress is not None and self.task is not None:
            self.progress.update(self.task, description=text)

    def __call__(self, stage: str, info: dict[str, Any]) -> None:
        if stage == "milp":
            self._say("MILP task assignment (HiGHS)…")
        elif stage == "milp_done" and self.progress is not None:
            a = info["assignment"]
            # print, not log: no time stamp, no source location in the user's output
            self.progress.console.print(
                f"MILP {a.status} in {info['time']:.2f} s (gap {100 * a.mip_gap:.1f} %): "
                + "; ".join(f"{vid}: {' '.join(ids) or '—'}"
                            for vid, ids in a.task_order().items())
                + f" (makespan {a.makespan:.1f} s)", highlight=False)
        elif stage == "build":
            self._say("building the NLP (CasADi)…")
        elif stage == "solve":
            self._say(f"IPOPT: {info['n_x']} variables, {info['n_g']} constraints…")
        elif stage == "iteration":
            self._say(f"IPOPT iteration {info['iteration']}: ρ̃ = {info['smooth']:+.4f}")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from executor.cli.options import EXIT_FAILED, EXIT_OK, InputError, output_file
    from executor.cli.options import report_bad_input as bad
    from planning.assignment import AssignmentError
    from planning.mission import MissionError, load_mission

    err = Console(stderr=True)
    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        return bad(exc, PROG)
    try:
        output_file(args.output, "--output")
    except InputError as exc:
        return bad(exc, PROG)
    weighted = args.weighted
    if weighted is True and mission.weights is None:
        return bad(f"{args.mission}: weights: --weighted needs a 'weights' section", PROG)
    if weighted is None and mission.weights is None:
        weighted = False
    from executor.cli.options import verbosity
    from planning.assignment import MilpLimits
    from planning.optimizer import OptimizerOptions, plan_mission
    from planning.plan_io import write_plan

    verbose = verbosity(args) > 0  # -v/--verbose (executor/cli/main.py): the solvers' own output
    options = OptimizerOptions(stop_at_exact=args.stop_at, print_level=5 if verbose else 0)
    console = Console(stderr=True) if args.json else Console()
    quiet = bool(getattr(args, "quiet", False))
    saved_stdout = None
    if args.json:  # native libraries must not write into the JSON on stdout
        sys.stdout.flush()
        saved_stdout = os.dup(1)
        os.dup2(2, 1)
    try:
        with _ProgressLine(console, enabled=not quiet and not verbose) as progress:
            try:
                plan = plan_mission(mission, init=args.init, weighted=weighted, options=options,
                                    progress=progress, milp_limits=MilpLimits(),
                                    verbose=verbose)
            finally:
                if saved_stdout is not None:
                    sys.stdout.flush()
                    os.dup2(saved_stdout, 1)
                    os.close(saved_stdout)
    except (AssignmentError, ValueError) as exc:
        return bad(f"{args.mission}: {exc}".splitlines()[0], PROG)
    written = None
    if plan.feasible or args.force:
        try:
            written = write_plan(plan, args.output)
        except OSError as exc:
            return bad(f"{args.output}: --output: cannot write: {exc.strerror or exc}", PROG)
    summary = _summary(plan)
    summary["output"] = str(written) if written else None
    fill = written is not None and getattr(args, "solver_cache", True)
    if args.json:
        if fill:
            summary["solver_cache"] = _fill_solver_cache(plan, console, show=False)
        print(json.dumps(_json_safe(summary)))
    else:
        _print_tables(console, plan, summary, written, quiet=quiet)
        if not plan.feasible and not args.force:
            err.print("plan is infeasible; not written (use --force to write it anyway)")
        if fill:
            _fill_solver_cache(plan, console, show=not quiet)
    return EXIT_OK if plan.feasible else EXIT_FAILED


def _fill_solver_cache(plan: Any, console: Any, show: bool) -> dict[str, Any]:
    """Build the graphs of the replanning and reassignment solvers a flight of ``plan``
    prepares into the on-disk solver cache (:meth:`planning.replan.Replanner.cache_graphs`),
    so that its first flight loads them instead of building them while the fleet waits; a
    transient progress line while it runs and one line after. Nothing when the cache is off
    (``STLFLEET_SOLVER_CACHE=off``)."""
    from planning.optimizer.disk_cache import cache_dir
    from planning.replan import Replanner

    directory = cache_dir()
    if directory is None:
        return {"directory": None, "built": 0, "seconds": 0.0}
    t0 = time.perf_counter()
    with _ProgressLine(console, enabled=show) as line:
        def on_step(i: int, total: int, step: Any, built: bool) -> None:
            line._say(f"replanning solvers for the flight: {i}/{total} "
                      f"({step.group}: {step.label})…")

        built = Replanner(plan.mission).cache_graphs(on_step=on_step)
    seconds = time.perf_counter() - t0
    if show:
        console.print(f"replanning solvers cached for this plan in {seconds:.1f} s ({built} "
                      f"built now) in {directory}: its flights load them", highlight=False)
    return {"directory": str(directory), "built": built, "seconds": seconds}


def _json_safe(value: Any) -> Any:
    """NaN / inf become null (strict JSON), numpy scalars plain numbers."""
    import math

    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, str):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
