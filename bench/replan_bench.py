"""Replanning latency (speed goals live here, not in tests).

    python bench/replan_bench.py             # wind turbine, default sampling
    python bench/replan_bench.py --quick     # fewer cases
    python bench/replan_bench.py --mission scenarios/wind_turbine.yaml --seed 3

On the plan of the mission (``plan_mission``), measures :class:`planning.replan.Replanner` the
way the monitor drives it in flight (solvers pre-built and warmed by ``prepare`` at flight
start, the splice step and the deadline from the latency model, its quantile fed with every
measured latency):

* single-drone replans (paper §4.3): every drone, every ``--every`` s of the mission, pushed
  ``--offset`` m off its plan in ``--directions`` random directions with a velocity error of
  ``--dv`` m/s. Wall time of the whole ``replan`` call (windows, minimum-jerk fallback, solve,
  exact checks): median and p95 per result (rejoined / rest_of_mission / hold), per method
  (optimised / min_jerk / hold) and overall; how many splices would have been late (the result
  after the tick before the splice, mission clock at real time); plus a first replan without
  pre-built solvers;
* attrition replans: each drone lost at ``--loss-times``; the survivors get the remaining tasks
  (MILP + NLP on the pre-built reassignment solver + exact checks) from their plan states;
  median and p95 of the total and its parts, the tasks dropped (a loss at t = 2 s should drop
  nothing the others can serve).

* ``--jitter SCENARIO...``: the setpoint stream while the monitor prepares the solvers at
  flight start (``Replanner.prepare`` with the reassignment solvers, on its background thread):
  the plan of each scenario flown on ``sitl_mock`` vehicles (dry run, no fault) with the
  monitor ON; every mock logs the wall time of each setpoint it accepts (``--setpoint-log``);
  the gaps between them while ``prepare`` ran (``Monitor.prepare_window``) against the gaps
  after it, per drone count.

* ``--forecast FLIGHT.mcap...``: the monitor's forecast trigger replayed on a
  recorded flight (``executor demo --no-gust --out DIR``: DIR/flight.mcap): every
  ``forecast_every`` s per drone, the lag fit and the forecast of its remaining
  sub-specifications on the flown samples, as :meth:`executor.monitor.monitor.Monitor._forecast`
  does
  (the tasks' done state from the flown log); how often it would fire, and the closest a
  sub-specification the plan satisfies came to being forecast to fail (min predicted ρ).

Goals on the 2-core machine: single-drone p95 <= 100 ms with no late splice; attrition median
<= 0.5 s, p95 <= 1 s. The machine is shared: quote medians.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time

import numpy as np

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
                 seed: int) -> list[tuple[str, float, np.ndarray, np.ndarray, list[str]]]:
    """(drone, trigger time, position offset, velocity offset, route) per case."""
    m = plan.mission
    rng = np.random.default_rng(seed)
    ws = m.world.workspace
    cases = []
    for vid, traj in plan.trajectories.items():
        route = route_units(plan.assignment[vid])
        for t in np.arange(every, m.horizon - m.timing.home_hold - 1.0, every):
            p = traj.p[int(round(t / m.ts))]
            for _ in range(directions):
                # a push a drone can really get: it stays in the air, inside the workspace and
                # out of the obstacles (another direction is drawn otherwise)
                for _try in range(100):
                    d = rng.normal(size=3)
                    d /= np.linalg.norm(d)
                    q = p + offset * d
                    if ws.contains(q, margin=0.1) and not any(o.contains(q)
                                                              for o in m.obstacles):
                        break
                cases.append((vid, float(t), offset * d, dv * d, route))
    return cases


def _replanner(m, worker: bool) -> Replanner:
    rp = Replanner(m)
    if worker:
        rp.start_worker()
    return rp


def _prepare(rp: Replanner, vehicle_ids) -> None:
    if rp.remote is not None:
        pending = rp.remote.prepare(vehicle_ids)
        pending.event.wait()
    else:
        rp.prepare(vehicle_ids)


def bench_single(plan, cases, prepared: bool, worker: bool = True) -> dict[str, list[float]]:
    m = plan.mission
    ts = m.ts
    rp = _replanner(m, worker)
    if prepared:
        t0 = time.perf_counter()
        _prepare(rp, m.vehicle_ids)
        print(f"  prepare (build + warm: {len(rp.settings.buckets)} window buckets, rest-of-"
              f"mission and reassignment solvers, {len(m.vehicle_ids)} drones): "
              f"{time.perf_counter() - t0:.2f} s")
    refs = dict(plan.trajectories)
    out: dict[str, list[float]] = {"all": []}
    late = 0
    for vid, t, dp, dv, route in cases:
        wall0 = time.perf_counter()
        timing = rp.latency.splice("single", t, ts, wall_now=wall0)
        ref = reference_state(refs[vid], timing.splice_step)
        state = DroneState(ref.p + dp, ref.v + dv, np.zeros(3), timing.splice_time)
        req = ReplanRequest(vid, state, timing.splice_step, refs, route,
                            _done_at(plan, timing.splice_step), deadline=timing.deadline)
        # the checked minimum-jerk correction alone (what the flight falls back to), timed
        # in this process whatever the worker does
        t_mj, c_mj = time.perf_counter(), time.thread_time()
        lim = rp.limits(vid)
        clipped = state.clipped(lim, ts)
        rp._min_jerk(req, clipped, rp._others(req), lim, [], rp.windows(req, clipped, lim))
        out.setdefault("min-jerk (checked)", []).append(time.perf_counter() - t_mj)
        out.setdefault("min-jerk CPU", []).append(time.thread_time() - c_mj)
        wall0 = time.perf_counter()
        timing = rp.latency.splice("single", t, ts, wall_now=wall0)
        req.splice_step, req.deadline = timing.splice_step, timing.deadline
        res = rp.replan(req)
        elapsed = time.perf_counter() - wall0
        rp.latency.observe("single", elapsed, res.hit_deadline)
        # late as the flight would refuse it: the result after the tick before the splice
        # (mission clock at real time), or after the deadline the replanner was given
        if t + elapsed > timing.splice_time - ts or time.perf_counter() > timing.deadline:
            late += 1
        out["all"].append(elapsed)
        out.setdefault(res.result, []).append(elapsed)
        out.setdefault(f"method {res.method}", []).append(elapsed)
        out.setdefault("lead", []).append(timing.lead)
    out["late"] = [float(late)]
    rp.close()
    return out


def bench_attrition(plan, loss_times: list[float], worker: bool = True
                    ) -> dict[str, list[float]]:
    m = plan.mission
    ts = m.ts
    out: dict[str, list[float]] = {"total": [], "milp": [], "build": [], "solve": []}
    rp = _replanner(m, worker)
    t0 = time.perf_counter()
    _prepare(rp, m.vehicle_ids)
    print(f"  prepare (as at flight start): {time.perf_counter() - t0:.2f} s")
    refs = dict(plan.trajectories)
    late = 0
    dropped_early: list[str] = []
    for lost in m.vehicle_ids:
        for t in loss_times:
            wall0 = time.perf_counter()
            timing = rp.latency.splice("attrition", t, ts, wall_now=wall0)
            k = timing.splice_step
            survivors = [v for v in m.vehicle_ids if v != lost]
            states = {s: reference_state(refs[s], k) for s in survivors}
            k_lost = int(round(t / ts))
            req = AttritionRequest({lost: refs[lost].p[k_lost]}, survivors, states, k, refs,
                                   _done_at(plan, k_lost), deadline=timing.deadline)
            res = rp.reassign(req)
            elapsed = time.perf_counter() - wall0
            rp.latency.observe("attrition", elapsed, res.hit_deadline)
            if t + elapsed > timing.splice_time - ts:
                late += 1
            out["total"].append(elapsed)
            out["milp"].append(res.milp_time)
            out["build"].append(res.build_time)
            out["solve"].append(res.solve_time)
            capable_drop = sorted(u for u, why in res.dropped.items()
                                  if "capabilities" not in why)
            if t <= 2.0:
                dropped_early += capable_drop
            print(f"  {lost} lost at t={t:4.1f} s: {'ok' if res.accepted else 'REFUSED'} "
                  f"{elapsed:5.2f} s (lead {timing.lead:.2f} s; MILP {res.milp_time:.2f}, build "
                  f"{res.build_time:.2f}, solve {res.solve_time:.2f}), ρ {res.robustness:+.3f}, "
                  f"dropped {sorted(res.dropped) or '-'}")
    out["late"] = [float(late)]
    out["dropped_early"] = [float(len(dropped_early))]
    rp.close()
    return out


def bench_ready(scenario: str, cache: str) -> None:
    """A fresh process (as ``executor fly`` starts): the time from its start to the solvers a
    flight waits for (every vehicle's and every loss's group), through the worker process,
    with the solver cache in ``cache`` (an empty directory: the first flight of a plan)."""
    import os
    import subprocess

    env = {**os.environ, "STLFLEET_SOLVER_CACHE": cache}
    for label in ("empty cache", "cache filled"):
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, __file__, "--ready-child", scenario],
                             capture_output=True, text=True, env=env, timeout=1800)
        wall = time.perf_counter() - t0
        if res.returncode != 0:
            print(f"  {scenario}: {label}: failed: {res.stderr.strip().splitlines()[-1:]}")
            continue
        fields = res.stdout.split()
        ready, vehicles = (float(x) - t0 for x in fields[:2])
        print(f"  {scenario:16s} {label:12s}: ready {ready:6.2f} s after the process started "
              f"(every vehicle's solvers {vehicles:6.2f} s; the worker's CPU until ready "
              f"{float(fields[2]):5.2f} s, imports included; process {wall:.1f} s)")


def bench_jitter(scenario: str, speedup: float, base_port: int, out_dir: str) -> None:
    """Fly ``scenario``'s plan on mocks with the monitor on; print the setpoint gaps during
    and after ``prepare`` (see the module docstring)."""
    import tempfile
    from dataclasses import replace
    from pathlib import Path

    from executor.bus.bus import Bus
    from executor.cli.commands.dry_run import MockFleetProcesses, mock_specs
    from executor.flight.flight import Flight, FlightOptions
    from executor.monitor.monitor import MonitorOptions, attach

    mission = load_mission(builtin_scenario(scenario))
    plan = plan_mission(mission)
    vehicles = tuple(v.model_copy(update={"url": f"udpin://127.0.0.1:{base_port + i}",
                                          "autopilot": "px4", "sysid": i + 1,
                                          "drag_feedforward": 1.0})
                     for i, v in enumerate(mission.vehicles))
    plan = replace(plan, mission=mission.model_copy(update={"vehicles": vehicles}))
    tmp = Path(tempfile.mkdtemp(prefix=f"jitter-{scenario}-", dir=out_dir))
    specs = mock_specs(plan, speedup)
    for sp in specs:
        sp.setpoint_log = str(tmp / f"setpoints-{sp.vehicle_id}.txt")
    fleet = MockFleetProcesses([replace(sp) for sp in specs]).start()
    bus = Bus.open(plan.mission.name, listen=[f"tcp/127.0.0.1:{base_port + 50}"])
    monitors = []
    try:
        flight = Flight(plan, options=FlightOptions(speedup=speedup),
                        log_path=tmp / "flight.mcap")
        monitors.append(attach(flight, plan, bus, MonitorOptions()))
        result = flight.run()
    finally:
        for mon in monitors:
            mon.close()
        bus.close()
        fleet.stop()
    mon = monitors[0]
    window = mon.prepare_window
    period = mission.ts / speedup
    print(f"  {scenario}: {len(vehicles)} drones, flight {result.stage} ok={result.ok}, "
          f"prepare {mon.prepare_time or float('nan'):.2f} s, setpoint period "
          f"{period * 1000:.0f} ms")
    if window is None:
        # still preparing when the flight ended: the whole stream ran alongside it
        print("    prepare had not finished when the flight ended: every gap is 'during'")
        window = (-np.inf, np.inf)
    during: list[float] = []
    after: list[float] = []
    for sp in specs:
        rows = [ln.split() for ln in Path(sp.setpoint_log).read_text().splitlines()
                if not ln.startswith("#")]
        wall = np.array([float(r[0]) for r in rows if len(r) >= 4 and r[3] == "1"])
        if len(wall) < 2:
            continue
        gaps = np.diff(wall)
        mid = wall[1:]
        during += gaps[(mid >= window[0]) & (mid <= window[1])].tolist()
        after += gaps[mid > window[1] + 1.0].tolist()
    for name, gaps in (("during prepare", during), ("after prepare", after)):
        if gaps:
            arr = np.asarray(gaps) * 1000.0
            print(f"    {name:15s} n={len(arr):5d}  median {np.median(arr):6.1f} ms  p99 "
                  f"{np.percentile(arr, 99):6.1f} ms  max {arr.max():6.1f} ms")
        else:
            print(f"    {name:15s} no setpoints (the stream had not started / had ended)")


def bench_forecast(path: str) -> None:
    """Replay the monitor's forecast trigger on the flight log ``path``."""
    from executor.log.flightlog import read_flight_log
    from executor.monitor.monitor import MonitorOptions
    from executor.monitor.prediction import best_lag, forecast_specs
    from planning.task_service import ServiceTracker

    log = read_flight_log(path)
    plan = log.plan
    m = plan.mission
    ts = m.ts
    opts = MonitorOptions()
    n_grid = m.timing.steps + 1
    units = task_units(m)
    tracker = ServiceTracker(m)
    flown = {v: np.full((n_grid, 3), np.nan) for v in m.vehicle_ids}
    samples = sorted((float(t), vid, i) for vid, vl in log.vehicles.items() if vid in flown
                     for i, t in enumerate(vl.t) if 0.0 <= t <= m.horizon)
    next_at = dict.fromkeys(m.vehicle_ids, 0.0)
    quiet: dict[tuple[str, str], float] = {}
    fired: list[tuple[float, str, str, float]] = []
    closest: dict[str, float] = {}
    evaluations = 0
    n_win = int(round(opts.forecast_window / ts))
    home_steps = int(round(m.timing.home_hold / ts))
    for t, vid, i in samples:
        p = log.vehicles[vid].position[i]
        tracker.update(vid, t, p)
        k = int(round(t / ts))
        if k < n_grid:
            flown[vid][k] = p
        if t < next_at[vid] or t > m.horizon - m.timing.home_hold:
            continue
        next_at[vid] = t + opts.forecast_every
        if k < max(n_win // 2, 4):
            continue
        ks = np.arange(max(0, k - n_win), min(k, n_grid - 1) + 1)
        good = np.all(np.isfinite(flown[vid][ks]), axis=1)
        if good.sum() < max(4, n_win // 3):
            continue
        ref = plan.trajectories[vid]
        lag, _ = best_lag(ks[good] * ts, flown[vid][ks][good], ref,
                          max_lag=opts.forecast_max_lag)
        done = tracker.done()
        left = [units[u] for u in route_units(plan.assignment[vid]) if u not in done]
        v = m.vehicle(vid)
        specs = forecast_specs(ref, flown[vid], min(k, n_grid - 1), lag, left,
                               (v.home.lo, v.home.hi), home_steps, ts, vid)
        evaluations += 1
        for f in specs:
            if f.planned > 0:
                closest[f.name] = min(closest.get(f.name, np.inf), f.predicted)
            if f.at_risk and t >= quiet.get((vid, f.name), -np.inf):
                quiet[(vid, f.name)] = t + opts.forecast_cooldown
                fired.append((t, vid, f.name, f.predicted))
    print(f"forecast trigger replayed on {path}: {evaluations} forecasts, fired "
          f"{len(fired)} time(s)")
    for t, vid, name, rho in fired:
        print(f"  t={t:5.2f} s {vid}: {name} forecast ρ {rho:+.3f} m")
    worst = sorted(closest.items(), key=lambda kv: kv[1])[:5]
    print("  closest calls (min forecast ρ of a sub-spec the plan satisfies): "
          + ", ".join(f"{k} {r:+.3f} m" for k, r in worst))


def ready_child(scenario: str) -> int:
    """``--ready-child``: when (``time.perf_counter()``, the same clock in every process) every
    vehicle group and every loss group is ready."""
    m = load_mission(builtin_scenario(scenario))
    done: dict[str, float] = {}
    cpu: dict[str, float] = {}
    rp = Replanner(m)
    groups = {f"vehicle {v}" for v in m.vehicle_ids} | (
        {"reassignment"} if rp.settings.presence_reassignment
        else {f"loss {v}" for v in m.vehicle_ids})

    def progress(d: dict) -> None:
        if d["last_of_group"]:
            done[d["group"]] = time.perf_counter()
            cpu[d["group"]] = d["cpu"]

    rp.start_worker(on_progress=progress).prepare(m.vehicle_ids)
    while not groups <= set(done):
        time.sleep(0.02)
    vehicles = max(v for k, v in done.items() if k.startswith("vehicle"))
    print(f"{max(done.values()):.3f} {vehicles:.3f} {max(cpu.values()):.3f}")
    rp.close()
    return 0


def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "--ready-child":
        return ready_child(sys.argv[2])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(builtin_scenario("wind_turbine")))
    ap.add_argument("--every", type=float, default=1.0, help="s between replan times")
    ap.add_argument("--offset", type=float, default=1.2, help="m off the plan")
    ap.add_argument("--dv", type=float, default=0.5, help="m/s velocity error")
    ap.add_argument("--directions", type=int, default=3)
    ap.add_argument("--loss-times", type=float, nargs="+", default=[2.0, 4.0, 6.0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--jitter", nargs="+", metavar="SCENARIO",
                    help="only measure the setpoint stream during prepare, e.g. "
                         "wind_turbine wind_turbine_6")
    ap.add_argument("--speedup", type=float, default=2.0, help="--jitter flights' speedup")
    ap.add_argument("--base-port", type=int, default=19400, help="--jitter mocks' ports")
    ap.add_argument("--out", default="/tmp", help="--jitter flight logs' parent directory")
    ap.add_argument("--forecast", nargs="+", metavar="FLIGHT_MCAP",
                    help="only replay the monitor's forecast trigger on recorded flights")
    ap.add_argument("--load", type=int, default=0, metavar="N",
                    help="N busy processes (pure-Python spin loops) beside the measurement")
    ap.add_argument("--no-worker", action="store_true",
                    help="solve in this process (as before the worker process)")
    ap.add_argument("--ready", nargs="+", metavar="SCENARIO",
                    help="only the solver ready time of a fresh process, e.g. wind_turbine "
                         "wind_turbine_6 (empty cache, then filled)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from busy import busy

    print(f"load: {args.load} busy process(es); solver work "
          f"{'in this process' if args.no_worker else 'in a worker process'}")
    with busy(args.load):
        return _main(args)


def _main(args) -> int:
    if args.ready:
        import tempfile

        print("solver ready time (fresh process, worker, the flight's first groups)")
        for scenario in args.ready:
            bench_ready(scenario, tempfile.mkdtemp(prefix="stlfleet-solvers-"))
        return 0
    if args.forecast:
        for path in args.forecast:
            bench_forecast(path)
        return 0
    if args.jitter:
        print(f"setpoint stream during Replanner.prepare (speedup {args.speedup:g})")
        for i, scenario in enumerate(args.jitter):
            bench_jitter(scenario, args.speedup, args.base_port + 100 * i, args.out)
        return 0
    if args.quick:
        args.every, args.directions, args.loss_times = 2.0, 2, [2.0]
    mission = load_mission(args.mission)
    t0 = time.perf_counter()
    plan = plan_mission(mission)
    print(f"plan of {mission.name}: ρ = {plan.robustness:.3f}, feasible {plan.feasible}, "
          f"{time.perf_counter() - t0:.1f} s")
    cases = single_cases(plan, args.every, args.offset, args.dv, args.directions, args.seed)
    print(f"\nsingle-drone replans ({len(cases)} cases: {args.offset} m and {args.dv} m/s off "
          f"the plan, every {args.every} s, {args.directions} directions)")
    worker = not args.no_worker
    warm = bench_single(plan, cases, prepared=True, worker=worker)
    for key in sorted(k for k in warm if k not in ("late", "lead")):
        print(f"  {key:22s} {_stats(warm[key])}")
    print(f"  splice lead (mission s)  median {statistics.median(warm['lead']):.3f} s, "
          f"late splices {int(warm['late'][0])}")
    clear_cache()
    print("\n  without pre-built solvers (fresh optimiser cache, first replans build them):")
    cold = bench_single(plan, cases[: max(3, len(cases) // 4)], prepared=False,
                        worker=worker)
    print(f"  {'all':22s} {_stats(cold['all'])}, late splices {int(cold['late'][0])}")
    clear_cache()
    print(f"\nattrition replans (each drone lost at t = {args.loss_times} s)")
    att = bench_attrition(plan, args.loss_times, worker=worker)
    for part in ("total", "milp", "build", "solve"):
        print(f"  {part:22s} {_stats(att[part])}")
    p95 = float(np.percentile(warm["all"], 95)) * 1000.0
    att_med = statistics.median(att["total"])
    att_p95 = float(np.percentile(att["total"], 95))
    mj = float(np.percentile(warm["min-jerk (checked)"], 99)) * 1000.0
    mj_cpu = float(np.percentile(warm["min-jerk CPU"], 99)) * 1000.0
    print(f"\nminimum-jerk correction (checked) p99 {mj:.1f} ms wall, {mj_cpu:.1f} ms CPU "
          f"(<= 10 ms: {'met' if mj <= 10 else 'NOT met'})")
    print(f"goals: single-drone p95 {p95:.0f} ms (<= 100 ms: "
          f"{'met' if p95 <= 100 else 'NOT met'}), late splices {int(warm['late'][0])} "
          f"(0: {'met' if warm['late'][0] == 0 else 'NOT met'}); attrition median "
          f"{att_med:.2f} s (<= 0.5 s: {'met' if att_med <= 0.5 else 'NOT met'}), p95 "
          f"{att_p95:.2f} s (<= 1 s: {'met' if att_p95 <= 1 else 'NOT met'}), late "
          f"{int(att['late'][0])}, tasks a survivor could serve dropped after a loss at "
          f"t <= 2 s: {int(att['dropped_early'][0])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
