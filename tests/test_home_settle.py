"""The planner's home specs start T_st earlier than the mission's own (□_[N−n_hm−n_st, N]);
every other spec, and the specs a flight is judged by, keep □_[N−n_hm, N]."""

from __future__ import annotations

import pytest

from planning.mission import MissionError, mission_from_dict, mission_to_dict
from planning.specs import MissionSpec


def _window(spec: MissionSpec, name: str) -> tuple[int, int]:
    sub = next(s for s in spec.subspecs if s.name == name)
    return sub.formula.interval.a, sub.formula.interval.b


def test_the_planner_is_home_earlier_than_the_mission_asks(turbine):
    n = turbine.timing.steps
    n_hm = round(turbine.timing.home_hold / turbine.ts)
    n_st = round(turbine.timing.home_settle / turbine.ts)
    assert n_st > 0
    judged = MissionSpec.build(turbine)
    planned = MissionSpec.build(turbine, home="settle")
    for vid in turbine.vehicle_ids:
        assert _window(judged, f"hm.{vid}") == (n - n_hm, n)
        assert _window(planned, f"hm.{vid}") == (n - n_hm - n_st, n)
    assert [s.name for s in judged.subspecs] == [s.name for s in planned.subspecs]


def test_the_optimizer_plans_with_the_settle_window(turbine):
    from planning.optimizer import TrajectoryOptimizer

    opt = TrajectoryOptimizer(turbine)
    n = turbine.timing.steps
    hold = round((turbine.timing.home_hold + turbine.timing.home_settle) / turbine.ts)
    assert _window(opt.spec, "hm.uav1") == (n - hold, n)


def test_hold_and_settle_must_fit_in_the_horizon(turbine):
    data = mission_to_dict(turbine)
    data["timing"]["home_settle"] = data["timing"]["horizon"]
    with pytest.raises(MissionError, match="home_hold \\+ home_settle"):
        mission_from_dict(data)


def test_a_plan_is_judged_by_the_missions_own_window(turbine, turbine_plan):
    positions = {vid: tr.p for vid, tr in turbine_plan.trajectories.items()}
    judged = MissionSpec.build(turbine)
    planned = MissionSpec.build(turbine, home="settle")
    assert planned.robustness(positions) == judged.robustness(positions)
    assert planned.robustness_by_spec(positions) == judged.robustness_by_spec(positions)
    assert turbine_plan.robustness == pytest.approx(judged.robustness(positions))
    # what the planner optimises: the settle window (more of the approach is inside the box)
    assert planned.smooth_robustness(positions) != judged.smooth_robustness(positions)
