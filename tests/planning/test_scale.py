"""Missions other than the paper's: two blades, 4–6 drones, asymmetric vertical limits, 12–24
targets plan feasibly; an infeasible one names the specifications that cannot be met."""

from __future__ import annotations

import numpy as np

from planning.mission import load_mission, mission_from_dict, mission_to_dict
from planning.optimizer import plan_mission, unreachable_specs

SIX = "scenarios/wind_turbine_6.yaml"


def _four(horizon: float):
    """4 drones (2 plain, 2 lidar), the 12 lower targets and both blades of the 6-drone mission."""
    data = mission_to_dict(load_mission(SIX))
    data["name"] = "wind_turbine_4"
    data["vehicles"] = [v for v in data["vehicles"] if v["id"] in ("uav3", "uav4", "uav5", "uav6")]
    data["targets"] = [t for t in data["targets"] if int(t["id"][1:]) <= 12]
    data["timing"] = {"ts": 0.05, "horizon": horizon, "home_hold": 1.0}
    return mission_from_dict(data, "wind_turbine_4")


def _check(plan) -> None:
    m = plan.mission
    assert plan.feasible, plan.stats["failing_specs"]
    assert plan.robustness > 0 and not plan.stats["failing_specs"]
    assert plan.stats["smooth_robustness"] <= plan.robustness
    for vid, tr in plan.trajectories.items():
        lim = m.vehicle(vid).limits
        # asymmetric vertical limits kept (climb faster than descend)
        assert np.all(tr.v >= lim.velocity.lo - 1e-6) and np.all(tr.v <= lim.velocity.hi + 1e-6)
        assert np.all(tr.a >= lim.acceleration.lo - 1e-6)
        assert np.all(tr.a <= lim.acceleration.hi + 1e-6)
    served = {v.side_id or v.task_id for vs in plan.assignment.values() for v in vs}
    assert served >= {t.id for t in m.targets} | {s.id for b in m.blades for s in b.sides}


def test_six_drone_scenario_has_asymmetric_limits_within_px4_defaults():
    m = load_mission(SIX)
    assert (len(m.vehicles), len(m.targets), len(m.blades), m.horizon) == (6, 24, 2, 30.0)
    for v in m.vehicles:
        for lim in (v.limits, v.replan_limits):
            assert lim.velocity.hi[2] > -lim.velocity.lo[2]  # climbs faster than it descends
            # PX4 defaults: MPC_Z_VEL_MAX_UP 3, MPC_Z_VEL_MAX_DN 1.5, MPC_ACC_UP_MAX 4,
            # MPC_ACC_DOWN_MAX 3, MPC_ACC_HOR_MAX 5 (on the horizontal norm)
            assert lim.velocity.hi[2] <= 3.0 and -lim.velocity.lo[2] <= 1.5
            assert lim.acceleration.hi[2] <= 4.0 and -lim.acceleration.lo[2] <= 3.0
            assert np.all(np.abs(lim.acceleration.hi[:2]) <= 5.0 / np.sqrt(2))


def test_six_drone_two_blade_mission_plans_feasibly():
    """~6 s on 2 cores (bench/plan_bench.py); under 20 s, so not marked slow."""
    _check(plan_mission(load_mission(SIX)))


def test_four_drone_two_blade_mission_plans_feasibly():
    _check(plan_mission(_four(20.0)))


def test_infeasible_mission_names_the_specs_that_cannot_be_met():
    """T_N = 6 s: the far targets and the blades cannot even be reached and left for home in
    time — the plan is infeasible, says so for those specs (a lower bound, not the solver's
    local optimum), and lists every failing spec."""
    mission = _four(6.0)
    proven = unreachable_specs(mission)
    assert proven and all(name.startswith(("tr.", "bla.")) for name in proven)
    assert all("needs at least" in why for why in proven.values())
    plan = plan_mission(mission)
    assert not plan.feasible
    failing = set(plan.stats["failing_specs"])
    assert set(proven) <= failing
    assert plan.stats["unreachable_specs"] == proven
    assert all(plan.specs[name] <= 0 for name in failing)
