"""The MILP (eq. 4) assigns every task once, to capable drones, in one tour per drone."""

from __future__ import annotations

import pytest

from planning.assignment import AssignmentError, assign_tasks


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
    assert a.status in ("optimal", "optimal_inaccurate", "user_limit")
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
