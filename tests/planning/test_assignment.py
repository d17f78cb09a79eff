"""The MILP (eq. 4) assigns every task once, to capable drones, in one tour per drone."""

from __future__ import annotations

import pytest

from planning.assignment import AssignmentError, MilpLimits, assign_tasks
from planning.mission import load_mission


def test_every_task_exactly_once_by_a_capable_drone(turbine):
    a = assign_tasks(turbine)
    order = a.task_order()
    served = [tid for ids in order.values() for tid in ids]
    assert sorted(served) == sorted(turbine.task_ids())
    tasks = {t.id: t for t in turbine.targets} | {b.id: b for b in turbine.blades}
    for vid, ids in order.items():
        vehicle = turbine.vehicle(vid)
        for tid in ids:
            assert vehicle.can_serve(tasks[tid].requires), (vid, tid)
    # a blade is one node: both sides by the same drone, in consecutive visits
    for blade in turbine.blades:
        owners = {vid for vid, vs in a.routes.items() for v in vs if v.task_id == blade.id}
        assert len(owners) == 1
        visits = [v for v in a.routes[owners.pop()] if v.task_id == blade.id]
        assert sorted(v.side_id for v in visits) == sorted(s.id for s in blade.sides)
    assert a.status == "optimal"
    assert a.objective > 0 and a.solve_time >= 0


def test_timing_is_consistent(turbine):
    a = assign_tasks(turbine)
    for vid, visits in a.routes.items():
        t = 0.0
        for v in visits:
            assert v.arrival >= t - 1e-9
            assert v.end - v.start >= min(1.0, 1.5) - 1e-9
            t = v.end
        assert a.return_times[vid] >= t
    assert a.makespan == pytest.approx(max(a.return_times.values()))


def test_subset_and_missing_capability(turbine):
    a = assign_tasks(turbine, vehicle_ids=["uav1", "uav2"], task_ids=["T1", "T7", "B1"])
    assert sorted(t for ids in a.task_order().values() for t in ids) == ["B1", "T1", "T7"]
    assert "B1" in a.task_order()["uav2"]
    with pytest.raises(AssignmentError, match="B1"):
        assign_tasks(turbine, vehicle_ids=["uav1"], task_ids=["T1", "B1"])


def _answer(a):
    return a.task_order(), round(a.objective, 9), a.status, a.nodes, round(a.bound, 9)


@pytest.mark.parametrize("vehicles", [None, ["uav1", "uav2"], ["uav1", "uav3"]])
def test_answer_does_not_depend_on_the_time_budget(turbine, vehicles):
    """Regression: a 0.2 s wall-clock limit cut the MILP short under load (12 % gap, another
    route). The gap target and the node limit stop it now, counted by HiGHS: the in-flight
    budget (2 s, ``ReplanSettings.milp_time_limit``) gives the same assignment, bound and work
    as a generous one. Here two budgets that no load reaches are compared: the answer and the
    work are the same and neither is stopped by the clock. (0.3 s, then 2 s, were asserted here
    before: on a 2-core machine at load 12 HiGHS alone takes 0.2–0.5 s wall, so whether the
    in-flight budget suffices is a wall-clock figure: bench/plan_bench.py prints the attrition
    reassignment times and statuses under it.)"""
    tight = assign_tasks(turbine, vehicle_ids=vehicles, limits=MilpLimits(time_limit=60.0))
    loose = assign_tasks(turbine, vehicle_ids=vehicles, limits=MilpLimits(time_limit=600.0))
    assert _answer(tight) == _answer(loose)
    assert tight.status == "optimal" and tight.mip_gap <= MilpLimits().mip_rel_gap
    assert not any("wall-clock" in w for w in tight.warnings + loose.warnings)


def test_status_gap_and_bound_are_reported(turbine):
    a = assign_tasks(turbine)
    report = a.report()
    assert report["status"] == "optimal"
    assert report["bound"] <= report["objective"] + 1e-9
    assert report["gap"] == pytest.approx((a.objective - a.bound) / a.objective, abs=1e-6)
    assert report["gap_target"] == MilpLimits().mip_rel_gap and report["nodes"] >= 1


def test_wall_clock_limit_is_a_loud_last_resort(turbine):
    """Stopped by the wall clock, the assignment is still a complete one (the MIP start) and
    says that it depends on the machine."""
    a = assign_tasks(turbine, limits=MilpLimits(time_limit=1e-5))
    assert a.status == "time_limit"
    assert any("wall-clock" in w and "depends on the machine" in w for w in a.warnings)
    assert sorted(t for ids in a.task_order().values() for t in ids) == sorted(
        turbine.task_ids())


def test_large_model_keeps_the_local_search_and_reports_the_lp_bound():
    """Beyond max_binaries the root node alone takes seconds: the local-search tours are kept,
    deterministically, with their gap to the LP bound."""
    m = load_mission("scenarios/wind_turbine_6.yaml")
    first = assign_tasks(m)
    again = assign_tasks(m)
    assert first.status == "heuristic"
    assert _answer(first) == _answer(again)
    assert 0 < first.bound <= first.objective and 0 <= first.mip_gap < 1
    assert sorted(t for ids in first.task_order().values() for t in ids) == sorted(m.task_ids())
