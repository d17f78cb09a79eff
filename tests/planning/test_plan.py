"""The wind-turbine plan satisfies its formula and every physical requirement (eq. 2, eq. 5)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planning.mission import mission_from_dict, mission_to_dict
from planning.specs import MissionSpec


def test_plan_satisfies_the_formula(turbine, turbine_plan):
    plan = turbine_plan
    assert plan.feasible
    assert plan.robustness > 0
    assert set(plan.specs) == set(MissionSpec.build(turbine).names)
    failing = {k: v for k, v in plan.specs.items() if not v > 0}
    assert not failing
    # re-evaluate independently of the optimiser's report
    spec = MissionSpec.build(turbine)
    positions = {vid: tr.p for vid, tr in plan.trajectories.items()}
    assert spec.robustness(positions) == pytest.approx(plan.robustness)


def test_limits_at_every_sample(turbine, turbine_plan):
    for vid, tr in turbine_plan.trajectories.items():
        lim = turbine.vehicle(vid).limits
        tol = 1e-6
        assert np.all(tr.v <= lim.velocity.hi + tol) and np.all(tr.v >= lim.velocity.lo - tol)
        assert np.all(tr.a <= lim.acceleration.hi + tol)
        assert np.all(tr.a >= lim.acceleration.lo - tol)
        assert len(tr.t) == turbine.timing.steps + 1
        assert tr.p[0] == pytest.approx(np.asarray(turbine.vehicle(vid).start))
        # the samples obey the discrete dynamics of eq. 5
        ts = turbine.ts
        assert np.allclose(tr.p[1:], tr.p[:-1] + ts * tr.v[:-1] + 0.5 * ts**2 * tr.a[:-1],
                           atol=1e-9)
        assert np.allclose(tr.v[1:], tr.v[:-1] + ts * tr.a[:-1], atol=1e-9)
        assert np.all(np.isfinite(tr.yaw))
        # the heading obeys the vehicle's yaw-rate and yaw-acceleration bounds
        yaw = np.unwrap(tr.yaw)
        assert np.max(np.abs(np.diff(yaw))) <= lim.yaw_rate * ts + 1e-9
        assert np.max(np.abs(np.diff(yaw, 2))) <= lim.yaw_acceleration * ts**2 + 1e-9


def test_separation_and_blade_band(turbine, turbine_plan):
    trajs = turbine_plan.trajectories
    gamma = turbine.safety.separation
    for a, b in itertools.combinations(trajs, 2):
        gap = np.linalg.norm(trajs[a].p - trajs[b].p, axis=1)
        assert gap.min() > gamma, (a, b, gap.min())
    sides = {s.id: (blade, s) for blade in turbine.blades for s in blade.sides}
    swept = set()
    for vid, visits in turbine_plan.assignment.items():
        tr = trajs[vid]
        for visit in visits:
            if visit.kind != "blade":
                continue
            blade, side = sides[visit.side_id]
            mask = (tr.t >= visit.start - 1e-9) & (tr.t <= visit.end + 1e-9)
            assert mask.sum() >= round(blade.sweep_time / turbine.ts) + 1
            lo, hi = blade.band
            for p in tr.p[mask]:
                assert lo < side.distance(p) < hi
                assert side.coverage.contains(p)
            swept.add(side.id)
    assert swept == set(sides)


def test_every_task_has_a_visit_by_a_capable_drone(turbine, turbine_plan):
    seen = {}
    for vid, visits in turbine_plan.assignment.items():
        for v in visits:
            seen[v.side_id or v.task_id] = vid
    targets = {t.id: t for t in turbine.targets}
    assert set(seen) == set(targets) | {s.id for b in turbine.blades for s in b.sides}
    for tid, t in targets.items():
        assert turbine.vehicle(seen[tid]).can_serve(t.requires)


def test_unreachable_target_is_reported(turbine):
    """A deadline too short to reach a target: infeasible, and that target is named."""
    from planning.optimizer import plan_mission

    data = mission_to_dict(turbine)
    near = next(t for t in data["targets"] if t["id"] == "T2")
    far = {"id": "T_far", "min": [2.6, 2.4, 4.4], "max": [3.8, 3.4, 5.6], "dwell": 1.0}
    data["targets"] = [near, far]
    data["blades"] = []
    data["timing"] = {"ts": 0.05, "horizon": 6.0, "home_hold": 1.0}
    mission = mission_from_dict(data, "unreachable")
    plan = plan_mission(mission)
    assert not plan.feasible
    assert plan.specs["tr.T_far"] <= 0
    assert "tr.T_far" in plan.stats["failing_specs"]


def test_eq5_margin_met_with_the_smooth_robustness_reported(turbine, turbine_plan):
    """The default scenario meets eq. 5 (ρ̃ >= ζ) on the plan's own samples, with
    ρ̃ <= ρ (sound), and the report's ρ̃ is the mission's ρ̃ recomputed independently."""
    from planning.specs import smooth_robustness_of

    stats = turbine_plan.stats
    zeta = turbine.planner.margin
    positions = {vid: tr.p for vid, tr in turbine_plan.trajectories.items()}
    smooth = smooth_robustness_of(turbine, positions)
    assert stats["smooth_robustness"] == pytest.approx(smooth, abs=1e-9)
    assert zeta <= smooth <= turbine_plan.robustness
    assert stats["eq5"]["met"] is True and stats["eq5"]["margin"] == zeta
    assert stats["smoothing"] == turbine.planner.lambdas.as_dict()
    assert stats["milp"]["status"] == "optimal"
    assert stats["milp"]["bound"] <= stats["milp"]["objective"] + 1e-9


def test_margin_constraint_in_ipopt_reaches_a_plan_meeting_eq5(turbine):
    """With ρ̃ >= ζ passed to IPOPT as a constraint the optimum meets it too (the default
    checks it on the optimum of ρ̃, where the constraint is inactive)."""
    from planning.optimizer import OptimizerOptions, plan_mission

    plan = plan_mission(turbine, options=OptimizerOptions(margin_constraint=True), reuse=False)
    assert plan.feasible
    assert plan.stats["eq5"]["constraint"] == "ipopt" and plan.stats["eq5"]["met"]
    assert plan.stats["smooth_robustness"] >= turbine.planner.margin - 1e-6


def test_progress_reports_ipopt_iterations_with_the_smooth_robustness(turbine):
    """The plan CLI's progress line is fed by this callback (planning never imports rich):
    stages in order, and one event per IPOPT iteration with its ρ̃."""
    from planning.optimizer import plan_mission

    events: list[tuple[str, dict]] = []
    plan = plan_mission(turbine, progress=lambda stage, info: events.append((stage, info)))
    stages = [s for s, _ in events]
    assert stages[0] == "milp" and stages[-1] == "done"
    assert stages.index("milp_done") < stages.index("build") < stages.index("solve")
    iterations = [info for s, info in events if s == "iteration"]
    assert len(iterations) >= plan.stats["iterations"]
    assert all({"iteration", "smooth", "infeasibility"} <= set(i) for i in iterations)
    assert iterations[-1]["smooth"] == pytest.approx(plan.stats["eq5"]["smooth_robustness"],
                                                     abs=0.05)
