"""The replanner ready before the mission clock, its worker process always ended, the shared
window solvers and the NLP cache, reassignments that change only what changed, and the drag
estimate frozen while a vehicle is corrected. Fake flights and buses (no mocks): fast."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from executor.monitor.monitor import Monitor, MonitorOptions
from planning.replan import (
    AttritionResult,
    Replanner,
    ReplanSettings,
    reference_state,
    route_units,
)

ROOT = Path(__file__).resolve().parents[2]
SMALL = ReplanSettings(buckets=(20,), mission_buckets=(1.0,))  # few solvers: a fast prepare


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    """A solver cache of this test only (inherited by the worker process)."""
    monkeypatch.setenv("STLFLEET_SOLVER_CACHE", str(tmp_path / "solvers"))


class FakeBus:
    def status_cache(self, own: bool = True) -> Any:
        return SimpleNamespace(get=lambda *a: None)

    def subscribe_status(self, cb: Any, own: bool = True) -> None:
        pass

    def publish_plan(self, msg: Any) -> None:
        pass

    def publish_event(self, msg: Any) -> None:
        pass

    def publish_status(self, msg: Any) -> None:
        pass

    def close(self) -> None:
        pass


class FakeFlight:
    """What the monitor uses of a Flight: hooks, start conditions, events, splices."""

    def __init__(self, start_conditions: bool = True) -> None:
        self.conditions: dict[str, Any] = {}
        self.events: list[tuple[str, str, dict[str, Any]]] = []
        self.splices: list[tuple[str, float]] = []
        self.now = math.nan
        self.drag: dict[str, Any] = {}
        if start_conditions:
            self.add_start_condition = self.conditions.__setitem__

    def add_tick_callback(self, cb: Any) -> None:
        pass

    def add_event_callback(self, cb: Any) -> None:
        pass

    def mission_time(self) -> float:
        return self.now

    def splice(self, vid: str, traj: Any, t: float) -> None:
        self.splices.append((vid, t))

    def event(self, kind: str, text: str, level: str = "info", vehicle: str | None = None,
              **fields: Any) -> None:
        self.events.append((kind, text, {"vehicle": vehicle, **fields}))

    def kinds(self, kind: str) -> list[tuple[str, str, dict[str, Any]]]:
        return [e for e in self.events if e[0] == kind]


def test_the_clock_waits_for_the_replanner_and_the_worker_is_ended(turbine_plan):
    flight = FakeFlight()
    mon = Monitor(flight, turbine_plan, FakeBus(), MonitorOptions(settings=SMALL)).start()
    try:
        check = flight.conditions["replanner"]
        ready, detail = check()
        assert not ready and detail == "solvers 0/3 vehicles, reassignment building", detail
        end = time.monotonic() + 600
        while not ready and time.monotonic() < end:
            time.sleep(0.2)
            ready, detail = check()
        assert ready and detail == "solvers 3/3 vehicles, reassignment ready", detail
        per_vehicle = [e for e in flight.kinds("replan_prepared") if e[2]["vehicle"]]
        assert sorted(e[2]["vehicle"] for e in per_vehicle) == ["uav1", "uav2", "uav3"]
        assert all(e[2]["prepare_time"] > 0 for e in per_vehicle)
        assert [e for e in flight.kinds("replan_prepared") if not e[2]["vehicle"]]
        proc = mon.replanner.remote._proc
        assert proc.is_alive()
    finally:
        mon.close()
    assert not proc.is_alive() and proc.exitcode == 0
    assert mon.replanner.remote is None


def test_no_replan_flies_without_a_replanner_and_says_so(turbine_plan):
    flight = FakeFlight()
    mon = Monitor(flight, turbine_plan, FakeBus(), MonitorOptions(replan=False)).start()
    mon.close()
    assert "replanner" not in flight.conditions
    assert mon.replanner.remote is None
    notes = flight.kinds("replan_off")
    assert len(notes) == 1 and "without a replanner" in notes[0][1]


def test_a_worker_left_open_is_ended_at_exit(tmp_path):
    """A process that exits without closing its replanner: the worker is ended by atexit
    (the process exits 0, no abort), and no worker process outlives it."""
    script = tmp_path / "leave_open.py"
    script.write_text(textwrap.dedent("""
        import sys
        from planning.mission import builtin_scenario, load_mission
        from planning.replan import Replanner

        if __name__ == "__main__":
            rp = Replanner(load_mission(builtin_scenario("wind_turbine")))
            worker = rp.start_worker()
            assert worker.call("ping", wait_until=None) > 0
            print(worker._proc.pid, flush=True)
            worker.prepare(["uav1", "uav2", "uav3"])  # a build under way at exit
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, env={**__import__("os").environ,
                                                      "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-2000:]
    pid = int(out.stdout.split()[0])
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(
        f"/proc/{pid}/status").read_text().lower()


def test_one_window_solver_serves_every_drone(turbine_plan):
    """The shared window solver (drones renamed in and out) gives the same solution as a
    solver built for that very drone."""
    from planning.optimizer import StateGuess, TrajectoryOptimizer

    plan = turbine_plan
    m = plan.mission
    rp = Replanner(m)
    vid, others = "uav2", ["uav1", "uav3"]
    shape = rp.shape([vid], 20, others)
    assert rp.canonical(shape)[0].vehicle_ids == ("uav1",)
    k = 40
    ref = plan.trajectories[vid]
    g = StateGuess(ref.p[k:k + 21] + 0.3, ref.v[k:k + 21], ref.a[k:k + 21])
    target = reference_state(ref, k + 20)
    fixed = {o: plan.trajectories[o].p[k:k + 21] for o in others}
    lim = m.vehicle(vid).replan_limits
    kwargs = dict(guess={vid: g}, initial={vid: (g.p[0], g.v[0])}, limits={vid: lim},
                  fixed=fixed, final={vid: (target.p, target.v)},
                  pins={vid: [(0, None, None, g.a[0])]})
    shared = rp.solve_here(shape, **kwargs)
    own = TrajectoryOptimizer(m, vehicle_ids=[vid], task_ids=(), steps=20, fixed_ids=others,
                              home=False, options=rp.settings.options, cache=False)
    alone = own.solve(kwargs["guess"], initial=kwargs["initial"], limits=kwargs["limits"],
                      fixed_positions=fixed, final=kwargs["final"], pins=kwargs["pins"])
    assert set(shared.p) == {vid}
    assert np.allclose(shared.p[vid], alone.p[vid], atol=1e-6)
    assert shared.status == alone.status


def test_a_corrupt_solver_cache_is_rebuilt_not_trusted(turbine_plan, tmp_path):
    from planning.optimizer import OptimizerOptions, StateGuess, TrajectoryOptimizer

    m = turbine_plan.mission
    opts = OptimizerOptions(max_iter=20)

    def build() -> TrajectoryOptimizer:
        return TrajectoryOptimizer(m, vehicle_ids=["uav1"], task_ids=(), steps=10,
                                   fixed_ids=["uav2"], home=False, options=opts)

    first = build()
    assert not first.cached
    files = list((tmp_path / "solvers").glob("*.nlp"))
    assert len(files) == 1
    assert build().cached
    data = bytearray(files[0].read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte
    files[0].write_bytes(bytes(data))
    again = build()
    assert not again.cached  # rebuilt, and stored again
    assert build().cached
    # the same mission flown on other ports (a dry run): the same graph, from the cache
    moved = m.model_copy(update={"vehicles": tuple(
        v.model_copy(update={"url": f"udpin://127.0.0.1:{30000 + i}", "sysid": 40 + i})
        for i, v in enumerate(m.vehicles))})
    assert TrajectoryOptimizer(moved, vehicle_ids=["uav1"], task_ids=(), steps=10,
                               fixed_ids=["uav2"], home=False, options=opts).cached
    ref = turbine_plan.trajectories["uav1"]
    g = {"uav1": StateGuess(ref.p[:11], ref.v[:11], ref.a[:11])}
    fixed = {"uav2": turbine_plan.trajectories["uav2"].p}
    a = first.solve(g, fixed_positions=fixed)
    b = again.solve(g, fixed_positions=fixed)
    assert np.allclose(a.p["uav1"], b.p["uav1"])


def _attrition_result(plan, routes: dict[str, list[str]], k: int) -> AttritionResult:
    trajs = {}
    for s in routes:
        ref = plan.trajectories[s]
        trajs[s] = type(ref)(s, ref.t.copy(), ref.p + 0.05, ref.v.copy(), ref.a.copy(),
                             ref.yaw.copy())
    return AttritionResult(True, trajs, routes, [], {}, {}, 0.3, {}, {}, k, 0.0, 0.0, 0.0,
                           0.1, "ok", "reassigned nothing to " + ", ".join(routes))


def test_a_reassignment_giving_nobody_anything_replaces_no_trajectory(turbine_plan):
    plan = turbine_plan
    flight = FakeFlight()
    flight.now = 2.0
    mon = Monitor(flight, plan, FakeBus(), MonitorOptions(replan=False))
    mon.lost["uav3"] = "test"
    k = int(round(2.5 / plan.mission.ts))
    same = {s: list(mon.routes[s]) for s in ("uav1", "uav2")}
    trig = SimpleNamespace(vehicle="uav3", reason="vehicle_lost uav3", t_mission=2.0,
                           wall=time.perf_counter(), fields={})
    assert mon._commit_attrition(trig, _attrition_result(plan, same, k))
    assert flight.splices == []  # no trajectory replaced
    assert mon.references["uav1"] is not None and mon.versions["uav1"] == plan.version
    events = flight.kinds("replan")
    assert events and events[-1][2]["result"] == "unchanged"


def test_a_reassignment_splices_only_the_vehicles_whose_tasks_changed(turbine_plan):
    plan = turbine_plan
    flight = FakeFlight()
    flight.now = 2.0
    mon = Monitor(flight, plan, FakeBus(), MonitorOptions(replan=False))
    mon.lost["uav3"] = "test"
    k = int(round(2.5 / plan.mission.ts))
    gained = route_units(plan.assignment["uav3"])[:1]
    routes = {"uav1": list(mon.routes["uav1"]) + gained, "uav2": list(mon.routes["uav2"])}
    assert mon._commit_attrition(SimpleNamespace(
        vehicle="uav3", reason="vehicle_lost uav3", t_mission=2.0, wall=time.perf_counter(),
        fields={}), _attrition_result(plan, routes, k))
    spliced = {vid for vid, _t in flight.splices}
    # uav1 got a task; uav2 kept its own (unless uav1's new samples clash with uav2's kept
    # reference, then both take theirs)
    assert "uav1" in spliced
    if spliced != {"uav1"}:
        assert spliced == {"uav1", "uav2"}


class FakeEstimator:
    def __init__(self) -> None:
        self.k = 1.0
        self.frozen_reason: str | None = None
        self.calls: list[str] = []

    def freeze(self, reason: str) -> None:
        self.frozen_reason = reason
        self.calls.append("freeze")

    def thaw(self) -> None:
        self.frozen_reason = None
        self.calls.append("thaw")


def test_the_drag_estimate_is_frozen_while_a_vehicle_is_corrected(turbine_plan):
    """A deviation beyond η freezes that vehicle's drag estimate (once), and it is thawed
    only when the vehicle is back within η/2 with no replan under way."""
    plan = turbine_plan
    flight = FakeFlight()
    est = FakeEstimator()
    flight.drag = {"uav1": est}
    mon = Monitor(flight, plan, FakeBus(), MonitorOptions(forecast=False))
    mon._pool.submit = lambda *a, **k: None  # the replan itself is not what is tested here
    ref = mon.references["uav1"]
    t = 3.0
    p = ref.sample(t)[0]

    def status(offset: float) -> Any:
        return SimpleNamespace(t_mission=t, position=tuple(p + np.array([offset, 0, 0])))

    mon._check_deviation("uav1", status(2.0 * mon.threshold), t)
    assert est.calls == ["freeze"] and "being replanned" in est.frozen_reason
    assert flight.kinds("drag_frozen")
    mon._check_deviation("uav1", status(2.0 * mon.threshold), t)  # still off: no new freeze
    mon._busy.clear()
    mon._check_deviation("uav1", status(0.8 * mon.threshold), t)  # within η, not η/2
    assert est.calls == ["freeze"]
    mon._check_deviation("uav1", status(0.2 * mon.threshold), t)
    assert est.calls == ["freeze", "thaw"] and est.frozen_reason is None
    assert flight.kinds("drag_thawed")



def test_preparation_threads_are_joined_on_close_and_never_daemons(turbine_plan):
    """Regression: the in-process warm-up (and, without a worker, the solver build) ran on
    daemon threads that close() did not join; a flight refused right after attach (the plan
    gate) could exit while one was in native code, which the interpreter unwinds by force at
    finalization: exit 134, 'FATAL: exception not rethrown'."""
    flight = FakeFlight()
    mon = Monitor(flight, turbine_plan, FakeBus(),
                  MonitorOptions(settings=SMALL, worker=False)).start()
    prep = [th for th in mon._threads if th.name in ("replan-warm-here", "replan-prebuild")]
    assert {th.name for th in prep} == {"replan-warm-here", "replan-prebuild"}
    assert not any(th.daemon for th in prep)
    mon.close()
    assert not any(th.is_alive() for th in prep)
