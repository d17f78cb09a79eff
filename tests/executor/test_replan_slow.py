"""Never late, never giving up (issue 13 §3): a replanner whose solver does not keep its deadline
still hands over a checked correction by the deadline, and a monitored flight with such a
replanner still splices it in time (no ``late`` replan).

The slow solver is injected by replacing ``TrajectoryOptimizer.solve`` with one that sleeps far
past any deadline before it solves. The time checks compare against that sleep (seconds), not
against a tight budget: they do not depend on the machine's load.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from planning.optimizer import TrajectoryOptimizer
from planning.replan import (
    AttritionRequest,
    DroneState,
    Replanner,
    ReplanRequest,
    ReplanSettings,
    reference_state,
    route_units,
    service_window,
    task_units,
)

SLEEP = 3.0  # s the injected solver sleeps before it solves (far past every deadline)


@pytest.fixture
def slow_solver(monkeypatch):
    """``TrajectoryOptimizer.solve`` sleeping SLEEP s first; the calls are counted."""
    calls: list[float] = []
    original = TrajectoryOptimizer.solve

    def slow(self, *args, **kwargs):
        calls.append(time.perf_counter())
        time.sleep(SLEEP)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(TrajectoryOptimizer, "solve", slow)
    return calls


def _transit(plan) -> tuple[str, int]:
    """(drone, step) a quarter into the longest transit between two of its tasks."""
    m = plan.mission
    units = task_units(m)
    best = (-1, "", 0)
    for vid, traj in plan.trajectories.items():
        windows = sorted(w for u in route_units(plan.assignment[vid])
                         if (w := service_window(units[u], traj.p, m.ts)) is not None)
        for (_s0, e0), (s1, _e1) in zip(windows, windows[1:], strict=False):
            gap = s1 - e0
            if gap > best[0]:
                best = (gap, vid, e0 + max(3, gap // 4))
    assert best[0] > 0
    return best[1], best[2]


def _pushed_request(plan, offset: float, deadline: float) -> ReplanRequest:
    m = plan.mission
    vid, k_s = _transit(plan)
    ref = plan.trajectories[vid]
    d = np.array([ref.p[k_s][0], ref.p[k_s][1], 0.0])
    out = d / np.linalg.norm(d)
    state = DroneState(ref.p[k_s] + offset * out, ref.v[k_s] + 0.3 * out, np.zeros(3),
                       k_s * m.ts)
    route = route_units(plan.assignment[vid])
    units = task_units(m)
    done = [u for u in route if (w := service_window(units[u], ref.p, m.ts)) and w[1] < k_s]
    return ReplanRequest(vid, state, k_s, dict(plan.trajectories), route, done,
                         deadline=deadline)


def test_a_solver_that_misses_its_deadline_cannot_make_a_replan_late(turbine_plan,
                                                                   slow_solver):
    """With a margin ζ no minimum-jerk correction reaches, the replanner asks the (slow)
    solver; it returns by the deadline anyway, with the checked minimum-jerk rejoin."""
    plan = turbine_plan
    m = plan.mission
    strict = m.model_copy(update={"planner": m.planner.model_copy(update={"margin": 5.0})})
    replanner = Replanner(strict)
    replanner.prepare(m.vehicle_ids, warm=False, attrition=False)  # built: the solve is slow
    t0 = time.perf_counter()
    req = _pushed_request(replace_mission(plan, strict), 1.0, t0 + 0.3)
    res = replanner.replan(req)
    back = time.perf_counter()
    assert slow_solver, "the solver was never asked: the test did not test anything"
    assert back - t0 < SLEEP / 2, back - t0  # back long before the solver
    assert res.accepted and res.method == "min_jerk", res.attempts
    assert res.hit_deadline
    assert any("busy until the deadline" in a for a in res.attempts), res.attempts
    assert res.safe and min(res.safety.values()) > 0


def test_a_reassignment_with_a_slow_solver_returns_by_its_deadline(turbine_plan, slow_solver):
    """A loss at t ≈ 2.3 s with a solver that misses the deadline: the reassignment still
    returns by its deadline — with the MILP's routes flown by the primitives when they pass
    the exact checks (method "route"), else refused with the reason (the survivors then fly
    their own checked plans on)."""
    plan = turbine_plan
    m = plan.mission
    replanner = Replanner(m)
    refs = dict(plan.trajectories)
    lost = m.vehicle_ids[0]
    survivors = [v for v in m.vehicle_ids if v != lost]
    k_s = int(round(2.3 / m.ts))
    states = {s: reference_state(refs[s], k_s) for s in survivors}
    t0 = time.perf_counter()
    res = replanner.reassign(AttritionRequest({lost: refs[lost].p[k_s]}, survivors, states,
                                              k_s, refs, (), deadline=t0 + 1.5))
    back = time.perf_counter()
    assert slow_solver
    assert back - t0 < SLEEP - 0.5, back - t0  # back long before the solver
    assert res.hit_deadline
    if res.accepted:
        assert res.method == "route" and min(res.safety.values()) > 0, res.message
    else:
        assert not res.trajectories and "deadline" in res.message, res.message


def replace_mission(plan, mission):
    from dataclasses import replace

    return replace(plan, mission=mission)


# ---- in flight ---------------------------------------------------------------------------------


@pytest.fixture
def min_jerk_not_enough(monkeypatch):
    """The minimum-jerk correction reported below the margin ζ, so that every replan asks the
    solver for a better one (instead of returning the correction at once)."""
    original = Replanner._min_jerk

    def lowered(self, *args, **kwargs):
        res = original(self, *args, **kwargs)
        if res is not None:
            res.robustness = min(res.robustness, 0.5 * self.mission.planner.margin)
        return res

    monkeypatch.setattr(Replanner, "_min_jerk", lowered)


@pytest.mark.slow
def test_a_gust_with_a_slow_solver_is_still_corrected_in_time(tmp_path, turbine_plan,
                                                              slow_solver, min_jerk_not_enough):
    """The monitor's replanner with a solver that misses every deadline (solvers built on
    demand, on the replanner's worker), asked for every correction: the gust is still
    corrected by the checked minimum-jerk correction, spliced in time — no ``late`` replan, no
    hold — and the mission is flown to its end, every vehicle landed."""
    from ports import free_block
    from test_monitor import _landed, _safety_ok, fly_monitored, gust_faults

    from executor.monitor.monitor import MonitorOptions

    plan = turbine_plan
    duration = 1.5
    vid, t_gust, faults = gust_faults(plan, tmp_path, duration)
    # the solver slowed in this process (the fixture): the monitor's solves run here
    f = fly_monitored(plan, 2.0, tmp_path, free_block(70), faults,
                      MonitorOptions(prebuild=False, worker=False))
    assert f.result.stage == "done" and f.result.ok, (f.result.problems, f.result.lost)
    replans = f.log.events_of("replan")
    assert replans, f"no replan ({vid} gust at t={t_gust:.2f} s)"
    results = [e.fields["result"] for e in replans]
    assert "late" not in results and "hold" not in results, [e.fields for e in replans]
    assert "rejoined" in results, results
    # the solver was asked and did not answer by the deadline: the checked correction was flown
    # (of the replans spliced: one that kept its plan, a forecast that found only a hold, has
    # no plan version and flew nothing new)
    slow = [e for e in replans if e.fields["hit_deadline"]
            and e.fields["plan_version"] is not None
            and any("busy until the deadline" in a for a in e.fields["attempts"])]
    assert slow and slow_solver, [e.fields["attempts"] for e in replans]
    assert {e.fields["method"] for e in slow} == {"min_jerk"}
    # what was spliced is a checked correction, whatever the solver did
    for e in replans:
        if e.fields["result"] == "rejoined":
            assert e.fields["method"] in ("min_jerk", "optimised")
            assert e.fields["safety_min"] is None or e.fields["safety_min"] > 0 \
                or e.fields["recovering"], e.fields
    _safety_ok(f.analysis)
    _landed(f)


def slow_solves_in_the_worker() -> None:
    """Worker initializer: every ``TrajectoryOptimizer.solve`` there sleeps SLEEP s first."""
    original = TrajectoryOptimizer.solve

    def slow(self, *args, **kwargs):
        time.sleep(SLEEP)
        return original(self, *args, **kwargs)

    TrajectoryOptimizer.solve = slow


def test_a_worker_whose_solves_miss_every_deadline_cannot_make_a_replan_late(turbine_plan):
    """The worker process's solver sleeping far past every deadline: the replan still comes
    back by its deadline, with the checked minimum-jerk rejoin computed in this process."""
    plan = turbine_plan
    m = plan.mission
    strict = m.model_copy(update={"planner": m.planner.model_copy(update={"margin": 5.0})})
    # the search goes on to the deadline (no 80 ms cap): the solver is asked whatever the load
    # (one window bucket, no rest of mission: a single solver to build first)
    replanner = Replanner(strict, ReplanSettings(search_budget=None, buckets=(160,),
                                                 rest_of_mission=False))
    worker = replanner.start_worker(initializer=slow_solves_in_the_worker)
    try:
        worker.prepare(m.vehicle_ids, attrition=False, warm=False).event.wait(600)
        t0 = time.perf_counter()
        res = replanner.replan(_pushed_request(replace_mission(plan, strict), 1.0, t0 + 1.0))
        back = time.perf_counter()
        assert back - t0 < SLEEP - 1.0, back - t0  # back long before the solver
        assert res.accepted and res.method == "min_jerk", res.attempts
        assert res.hit_deadline
        assert any("busy until the deadline" in a for a in res.attempts), res.attempts
    finally:
        replanner.close()
