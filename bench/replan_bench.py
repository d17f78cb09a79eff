"""Replanning latency (speed goals live here, not in tests).

    /work/venv/bin/python bench/replan_bench.py             # wind turbine, default sampling
    /work/venv/bin/python bench/replan_bench.py --quick     # fewer cases
    /work/venv/bin/python bench/replan_bench.py --mission scenarios/wind_turbine.yaml --seed 3

On the plan of the mission (``plan_mission``), measures :class:`planning.replan.Replanner`:

* single-drone replans (paper §4.3): every drone, every ``--every`` s of the mission, pushed
  ``--offset`` m off its plan in ``--directions`` random directions with a velocity error of
  ``--dv`` m/s, replanned from there with the solvers pre-built as at flight start
  (:meth:`Replanner.prepare`); wall time of the whole ``replan`` call (windows, solve, exact
  checks), median and p95, per result (rejoined / rest_of_mission / hold) and overall; plus the
  same without pre-built solvers (a first replan that builds its own);
* attrition replans: each drone lost at ``--loss-times``; the survivors get the remaining tasks
  (MILP + NLP + exact checks) from their plan states, in a fresh optimiser cache each time (the
  shape of such a problem is new in flight too) after one MILP warm-up (as ``prepare`` does);
  median and p95 of the total, and of its MILP / NLP build / NLP solve parts.

Goals on the 2-core machine: single-drone replan <= 100 ms median (the paper: under 1 s),
attrition replan <= 3 s.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time

import numpy as np

from planning.assignment import assign_tasks
from planning.mission import builtin_scenario, load_mission
from planning.optimizer import clear_cache, plan_mission
from planning.replan import (
    AttritionRequest,
    DroneState,
    Replanner,
    ReplanRequest,
    reference_state,
    route_units,
    service_window,
    task_units,
)


def _stats(values: list[float]) -> str:
    if not values:
        return "   n=0"
    arr = np.asarray(values) * 1000.0
    return (f"n={len(arr):3d}  median {np.median(arr):7.1f} ms  p95 {np.percentile(arr, 95):7.1f}"
            f" ms  max {arr.max():7.1f} ms")


def _done_at(plan, k: int) -> list[str]:
    """Units whose service in the plan is over by step k (what the tracker would have seen)."""
    m = plan.mission
    units = task_units(m)
    out = []
    for vid, traj in plan.trajectories.items():
        for u in route_units(plan.assignment[vid]):
            w = service_window(units[u], traj.p, m.ts)
            if w is not None and w[0] + round(units[u].duration / m.ts) < k:
                out.append(u)
    return out


def single_cases(plan, every: float, offset: float, dv: float, directions: int,
                 seed: int) -> list[tuple[str, int, DroneState, list[str]]]:
    m = plan.mission
    rng = np.random.default_rng(seed)
    ts = m.ts
    cases = []
    for vid, traj in plan.trajectories.items():
        route = route_units(plan.assignment[vid])
        for t in np.arange(every, m.horizon - m.timing.home_hold - 1.0, every):
            k = int(round(t / ts))
            for _ in range(directions):
                d = rng.normal(size=3)
                d /= np.linalg.norm(d)
                state = DroneState(traj.p[k] + offset * d, traj.v[k] + dv * d, np.zeros(3), t)
                cases.append((vid, k, state, route))
    return cases


def bench_single(plan, cases, prepared: bool) -> dict[str, list[float]]:
    m = plan.mission
    rp = Replanner(m)
    if prepared:
        t0 = time.perf_counter()
        rp.prepare(m.vehicle_ids)
        print(f"  prepare (build + warm {len(rp.settings.buckets)} buckets x "
              f"{len(m.vehicle_ids)} drones, MILP warm-up): {time.perf_counter() - t0:.2f} s")
    refs = dict(plan.trajectories)
    by_result: dict[str, list[float]] = {}
    for vid, k, state, route in cases:
        res = rp.replan(ReplanRequest(vid, state, k, refs, route, _done_at(plan, k)))
        by_result.setdefault(res.result, []).append(res.total_time)
        by_result.setdefault("all", []).append(res.total_time)
    return by_result


def bench_attrition(plan, loss_times: list[float]) -> dict[str, list[float]]:
    m = plan.mission
    ts = m.ts
    out: dict[str, list[float]] = {"total": [], "milp": [], "build": [], "solve": []}
    dropped = 0
    first = m.targets[0]
    assign_tasks(m, vehicle_ids=m.capable_vehicles(first.requires)[:1], task_ids=[first.id])
    refs = dict(plan.trajectories)
    for lost in m.vehicle_ids:
        for t in loss_times:
            clear_cache()
            rp = Replanner(m)
            k = int(round(t / ts))
            survivors = [v for v in m.vehicle_ids if v != lost]
            states = {s: reference_state(refs[s], k) for s in survivors}
            req = AttritionRequest({lost: refs[lost].p[k]}, survivors, states, k, refs,
                                   _done_at(plan, k))
            res = rp.reassign(req)
            out["total"].append(res.total_time)
            out["milp"].append(res.milp_time)
            out["build"].append(res.build_time)
            out["solve"].append(res.solve_time)
            dropped += len(res.dropped)
            print(f"  {lost} lost at t={t:4.1f} s: {'ok' if res.accepted else 'REFUSED'} "
                  f"{res.total_time:5.2f} s (MILP {res.milp_time:.2f}, build "
                  f"{res.build_time:.2f}, solve {res.solve_time:.2f}), ρ {res.robustness:+.3f}, "
                  f"dropped {sorted(res.dropped) or '-'}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_scenario("wind_turbine")))
    ap.add_argument("--every", type=float, default=1.0, help="s between replan times")
    ap.add_argument("--offset", type=float, default=1.2, help="m off the plan")
    ap.add_argument("--dv", type=float, default=0.5, help="m/s velocity error")
    ap.add_argument("--directions", type=int, default=3)
    ap.add_argument("--loss-times", type=float, nargs="+", default=[2.0, 4.0, 6.0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.quick:
        args.every, args.directions, args.loss_times = 2.0, 2, [3.0]
    mission = load_mission(args.mission)
    t0 = time.perf_counter()
    plan = plan_mission(mission)
    print(f"plan of {mission.name}: ρ = {plan.robustness:.3f}, feasible {plan.feasible}, "
          f"{time.perf_counter() - t0:.1f} s")
    cases = single_cases(plan, args.every, args.offset, args.dv, args.directions, args.seed)
    print(f"\nsingle-drone replans ({len(cases)} cases: {args.offset} m and {args.dv} m/s off "
          f"the plan, every {args.every} s, {args.directions} directions)")
    warm = bench_single(plan, cases, prepared=True)
    for result, times in sorted(warm.items()):
        print(f"  {result:16s} {_stats(times)}")
    clear_cache()
    print("\n  without pre-built solvers (fresh optimiser cache, first replans build them):")
    cold = bench_single(plan, cases[: max(3, len(cases) // 4)], prepared=False)
    print(f"  {'all':16s} {_stats(cold['all'])}")
    print(f"\nattrition replans (each drone lost at t = {args.loss_times} s)")
    att = bench_attrition(plan, args.loss_times)
    for part in ("total", "milp", "build", "solve"):
        print(f"  {part:16s} {_stats(att[part])}")
    med = statistics.median(warm["all"]) * 1000.0
    att_med = statistics.median(att["total"])
    print(f"\ngoals: single-drone median {med:.0f} ms (<= 100 ms: "
          f"{'met' if med <= 100 else 'NOT met'}), attrition median {att_med:.2f} s (<= 3 s: "
          f"{'met' if att_med <= 3 else 'NOT met'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
