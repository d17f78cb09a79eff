"""Planning benchmark (speed goals live here, not in tests).

    python bench/plan_bench.py            # medians on the wind turbine + scaling table
    python bench/plan_bench.py --quick    # fewer repetitions, a smaller scaling table
    python bench/plan_bench.py --no-scaling --runs 5

Prints, for ``scenarios/wind_turbine.yaml``:

* fresh process (subprocess per run): whole plan MILP + NLP build + solve, median, plus the
  process wall time including imports;
* solver reused (one process, the NLP built once per mission shape): MILP, solve, total medians,
  iterations, exact robustness ρ and smooth robustness ρ̃ (eq. 5 asks ρ̃ >= ζ);
* the assignment MILP (eq. 4, cvxpy + HiGHS) in a fresh process: cvxpy's import, the first
  solve (compiling the mission's model), a second solve (the cached model: parameters only);
* attrition reassignment: ``assign_tasks`` for the survivors of each single loss, from moved
  positions, in a loop (what the replanner calls in flight after its warm-up), median and max;
* peak memory (ru_maxrss);
* the shipped larger scenarios (6 drones / 24 targets / 2 blades / T_N 30 s, and the paper's
  full-scale turbine), each planned in a fresh process;
* a scaling table over drones (2..6), targets (5..30) and horizon (T_N, Ts) on synthetic
  missions made from the turbine scenario (targets on a grid behind the tower, drones in a row).

Goals on the 2-core machine (shared: quote medians): the paper scenario <= 2 s from a fresh
process and <= 0.5 s with the solver reused, its MILP <= 0.3 s, ρ̃ >= ζ = 0.2; the 6-drone,
24-target, 2-blade, T_N = 30 s mission <= 20 s from a fresh process.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FRESH = r"""
import json, time, sys
t0 = time.perf_counter()
from planning.mission import builtin_scenario, load_mission
from planning.optimizer import plan_mission
plan = plan_mission(load_mission(builtin_scenario(sys.argv[1])))
out = dict(plan.stats["times_s"]); out["process"] = time.perf_counter() - t0
out["robustness"] = plan.robustness; out["iterations"] = plan.stats["iterations"]
out["smooth"] = plan.stats["smooth_robustness"]; out["feasible"] = plan.feasible
out["milp_status"] = plan.stats["milp"]["status"]; out["milp_gap"] = plan.stats["milp"]["gap"]
print(json.dumps(out))
"""


MILP = r"""
import json, statistics, sys, time
import numpy as np
t0 = time.perf_counter()
import cvxpy  # noqa: F401
t_import = time.perf_counter() - t0
from planning.assignment import MilpLimits, assign_tasks
from planning.mission import builtin_scenario, load_mission
m = load_mission(builtin_scenario(sys.argv[1]))
t1 = time.perf_counter(); first = assign_tasks(m); t_first = time.perf_counter() - t1
t1 = time.perf_counter(); again = assign_tasks(m); t_again = time.perf_counter() - t1
req = {t.id: t.requires for t in m.targets} | {b.id: b.requires for b in m.blades}
rows = []
for rep in range(int(sys.argv[2])):
    for lost in m.vehicle_ids:
        surv = [v for v in m.vehicle_ids if v != lost]
        tasks = [t for t in m.task_ids() if any(m.vehicle(v).can_serve(req[t]) for v in surv)]
        origins = {v: np.asarray(m.vehicle(v).start) + [0.5, -0.3, 1.0 + 0.1 * rep] for v in surv}
        t1 = time.perf_counter()
        a = assign_tasks(m, vehicle_ids=surv, task_ids=tasks, origins=origins, t_start=4.0,
                         limits=MilpLimits(time_limit=2.0))
        rows.append((time.perf_counter() - t1, a.compile_time, a.solve_time, a.status))
print(json.dumps({"import": t_import, "first": t_first, "first_compile": first.compile_time,
                  "again": t_again, "again_compile": again.compile_time,
                  "attrition_median": statistics.median(r[0] for r in rows),
                  "attrition_max": max(r[0] for r in rows),
                  "attrition_compile": statistics.median(r[1] for r in rows),
                  "attrition_solve": statistics.median(r[2] for r in rows),
                  "statuses": sorted({r[3] for r in rows}), "calls": len(rows)}))
"""


def milp_run(name: str, reps: int) -> dict[str, Any]:
    """The MILP figures of a fresh process (see the module docstring)."""
    res = subprocess.run([sys.executable, "-c", MILP, name, str(reps)], capture_output=True,
                         text=True, cwd=ROOT, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def fresh_runs(name: str, runs: int) -> list[dict[str, Any]]:
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-c", FRESH, name], capture_output=True, text=True,
                             cwd=ROOT, check=True)
        data = json.loads(res.stdout.strip().splitlines()[-1])
        data["wall"] = time.perf_counter() - t0
        out.append(data)
    return out


def reused_runs(mission: Any, runs: int) -> list[dict[str, Any]]:
    from planning.optimizer import plan_mission

    plan_mission(mission)  # builds and caches the NLP for this shape
    out = []
    for _ in range(runs):
        plan = plan_mission(mission)
        row = dict(plan.stats["times_s"])
        row.update(robustness=plan.robustness, iterations=plan.stats["iterations"],
                   feasible=plan.feasible, smooth=plan.stats["smooth_robustness"])
        out.append(row)
    return out


def med(rows: list[dict[str, Any]], key: str) -> float:
    return statistics.median(float(r[key]) for r in rows)


def synthetic(base: Any, drones: int, targets: int, horizon: float, ts: float) -> Any:
    """The turbine scenario with ``targets`` 2 m boxes on a grid and ``drones`` in a row."""
    from planning.mission import mission_from_dict, mission_to_dict

    data = mission_to_dict(base)
    cols = 5
    data["targets"] = []
    for q in range(targets):
        x = -2.0 + (q % cols) * 1.0
        z = 1.4 + (q // cols) * 0.8
        y = 1.0 + 0.8 * ((q // cols) % 2)
        data["targets"].append({"id": f"T{q + 1}", "min": [x - 1, y - 1, z - 1],
                                "max": [x + 1, y + 1, z + 1], "dwell": 1.0})
    top = max(t["max"][2] for t in data["targets"]) + 0.5
    data["world"]["workspace"]["max"][2] = max(data["world"]["workspace"]["max"][2], top)
    template = data["vehicles"][0]
    data["vehicles"] = []
    for d in range(drones):
        x = -3.0 + 6.0 * d / max(drones - 1, 1)
        y = 2.9 if d % 2 == 0 else -2.9
        v = dict(template, id=f"uav{d + 1}", url=f"udpin://127.0.0.1:{14540 + d}",
                 start=[x, y, 1.0], home={"min": [x - 0.5, y - 0.5, 0.0],
                                          "max": [x + 0.5, y + 0.5, 2.0]},
                 capabilities=["zoom", "lidar"])
        data["vehicles"].append(v)
    data["timing"] = {"ts": ts, "horizon": horizon, "home_hold": 1.0}
    return mission_from_dict(data, f"synthetic-{drones}d-{targets}t")


def scaling(base: Any, quick: bool) -> list[dict[str, Any]]:
    from planning.optimizer import plan_mission

    cases = [(2, 5, 13.0, 0.05), (3, 9, 13.0, 0.05), (4, 9, 13.0, 0.05), (6, 9, 13.0, 0.05),
             (3, 15, 20.0, 0.05), (3, 30, 40.0, 0.1), (3, 9, 26.0, 0.05), (3, 9, 13.0, 0.1),
             (4, 12, 20.0, 0.05), (6, 24, 30.0, 0.05)]
    if quick:
        cases = [(2, 5, 13.0, 0.05), (3, 9, 13.0, 0.05), (4, 9, 13.0, 0.05), (3, 15, 20.0, 0.1),
                 (6, 24, 30.0, 0.05)]
    rows = []
    for drones, targets, horizon, ts in cases:
        mission = synthetic(base, drones, targets, horizon, ts)
        plan = plan_mission(mission, reuse=False)  # the whole pipeline, a new NLP each time
        st = plan.stats
        times = st["times_s"]
        rows.append({"drones": drones, "targets": targets, "T_N": horizon, "Ts": ts,
                     "vars": st["n_variables"], "milp": times["milp"], "build": times["build"],
                     "solve": times["solve_all"], "iterations": st["iterations"],
                     "robustness": plan.robustness, "smooth": st["smooth_robustness"]})
        print(f"  {drones} drones {targets:2d} targets T_N {horizon:4.0f} Ts {ts:.2f}: "
              f"{st['n_variables']:6d} vars, MILP {times['milp']:5.2f} s ({st['milp']['status']}"
              f"), build {times['build']:5.2f} s, solve {times['solve_all']:6.2f} s "
              f"({st['iterations']} it., {st['mu_strategy']}), exact ρ {plan.robustness:+.3f}, "
              f"ρ̃ {st['smooth_robustness']:+.3f}, feasible {plan.feasible}", flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-scaling", action="store_true")
    parser.add_argument("--scenario", default="wind_turbine")
    args = parser.parse_args()
    runs = 2 if args.quick else args.runs
    from planning.mission import builtin_scenario, load_mission

    mission = load_mission(builtin_scenario(args.scenario))
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average {load[0]:.1f} / {load[1]:.1f} / "
          f"{load[2]:.1f} (1 / 5 / 15 min) at the start")
    print(f"scenario {args.scenario}: {len(mission.vehicles)} drones, "
          f"{len(mission.targets)} targets, {len(mission.blades)} blades, "
          f"N = {mission.timing.steps}")
    fresh = fresh_runs(args.scenario, runs)
    print(f"fresh process ({runs} runs, medians): MILP {med(fresh, 'milp'):.3f} s "
          f"({fresh[0]['milp_status']}, gap {100 * fresh[0]['milp_gap']:.1f} %), build "
          f"{med(fresh, 'build'):.2f} s, solve {med(fresh, 'solve'):.2f} s, plan total "
          f"{med(fresh, 'total'):.2f} s, process incl. imports {med(fresh, 'process'):.2f} s,"
          f" iterations {med(fresh, 'iterations'):.0f}, exact ρ {med(fresh, 'robustness'):+.3f}"
          f", ρ̃ {med(fresh, 'smooth'):+.3f}")
    reused = reused_runs(mission, runs)
    print(f"solver reused ({runs} runs, medians): MILP {med(reused, 'milp'):.3f} s, solve "
          f"{med(reused, 'solve'):.2f} s, total {med(reused, 'total'):.2f} s, iterations "
          f"{med(reused, 'iterations'):.0f}, exact ρ {med(reused, 'robustness'):+.3f}, ρ̃ "
          f"{med(reused, 'smooth'):+.3f} (ζ = {mission.planner.margin}), feasible "
          f"{all(r['feasible'] for r in reused)}")
    milp = milp_run(args.scenario, 2 if args.quick else 5)
    print(f"assignment MILP (fresh process): import cvxpy {milp['import']:.2f} s, first solve "
          f"{milp['first']:.3f} s (cvxpy compile {milp['first_compile']:.3f} s), again "
          f"{milp['again']:.3f} s (cvxpy {milp['again_compile']:.3f} s); attrition "
          f"reassignment ({milp['calls']} calls): median {milp['attrition_median']:.3f} s, max "
          f"{milp['attrition_max']:.3f} s (cvxpy {milp['attrition_compile']:.3f} s, HiGHS "
          f"{milp['attrition_solve']:.3f} s), {', '.join(milp['statuses'])}", flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory (this process) {peak:.0f} MB")
    for name in ("wind_turbine_6", "wind_turbine_full"):
        other = load_mission(builtin_scenario(name))
        rows = fresh_runs(name, 1 if args.quick else 2)
        print(f"scenario {name} ({len(other.vehicles)} drones, {len(other.targets)} targets, "
              f"{len(other.blades)} blades, T_N {other.horizon:g} s, Ts {other.ts:g} s), fresh "
              f"process ({len(rows)} runs, medians): process {med(rows, 'process'):.2f} s "
              f"(MILP {med(rows, 'milp'):.2f} s {rows[0]['milp_status']}, build "
              f"{med(rows, 'build'):.2f} s, solve {med(rows, 'solve'):.2f} s, "
              f"{med(rows, 'iterations'):.0f} it.), exact ρ {med(rows, 'robustness'):+.3f}, ρ̃ "
              f"{med(rows, 'smooth'):+.3f}, feasible {all(r['feasible'] for r in rows)}",
              flush=True)
    load = os.getloadavg()
    print(f"load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")
    if not args.no_scaling:
        print("scaling (synthetic missions, one run each):")
        scaling(mission, args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
