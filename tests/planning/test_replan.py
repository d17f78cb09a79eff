"""The event-triggered replanner (paper §4.3) and the attrition reassignment, without MAVLink.

Every check of a replanned trajectory is made here independently of the replanner's own report:
the discrete dynamics of eq. 5, the relaxed limits, continuity at the splice and the rejoin, and
the EXACT robustness of the specifications (planning.specs.MissionSpec) on the new samples.
"""

from __future__ import annotations

import numpy as np
import pytest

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
from planning.specs import MissionSpec
from planning.trajectory import VehicleTrajectory

TOL = 1e-6


def _refs(plan) -> dict[str, VehicleTrajectory]:
    return dict(plan.trajectories)


def _transit(plan, margin: float = 0.25, ahead: float = 1.5) -> tuple[str, int]:
    """(drone, step) in the middle of the longest transit between two tasks of one drone."""
    m = plan.mission
    units = task_units(m)
    best: tuple[int, str, int] = (-1, "", 0)
    pad = int(round(margin / m.ts))
    for vid, traj in plan.trajectories.items():
        windows = sorted(w for u in route_units(plan.assignment[vid])
                         if (w := service_window(units[u], traj.p, m.ts)) is not None)
        for (_s0, e0), (s1, _e1) in zip(windows, windows[1:], strict=False):
            gap = (s1 - pad) - (e0 + pad)
            if gap > best[0] and (s1 - pad) - (e0 + pad + gap // 4) >= ahead / m.ts:
                best = (gap, vid, e0 + pad + gap // 4)
    assert best[0] > 0, "the plan has no transit between two tasks of one drone"
    return best[1], best[2]


def _outward(p: np.ndarray) -> np.ndarray:
    """Horizontal unit vector from the tower (the origin) to ``p``."""
    d = np.array([p[0], p[1], 0.0])
    return d / np.linalg.norm(d)


def _dynamics_ok(traj: VehicleTrajectory, k0: int, k1: int, ts: float) -> bool:
    p, v, a = traj.p[k0:k1 + 1], traj.v[k0:k1 + 1], traj.a[k0:k1 + 1]
    return bool(np.allclose(p[1:], p[:-1] + ts * v[:-1] + 0.5 * ts * ts * a[:-1], atol=TOL)
                and np.allclose(v[1:], v[:-1] + ts * a[:-1], atol=TOL))


def _within(traj: VehicleTrajectory, k0: int, k1: int, limits) -> bool:
    v, a = traj.v[k0:k1 + 1], traj.a[k0:k1]
    return bool(np.all(v <= limits.velocity.hi + TOL) and np.all(v >= limits.velocity.lo - TOL)
                and np.all(a <= limits.acceleration.hi + TOL)
                and np.all(a >= limits.acceleration.lo - TOL))


def _safety(mission, vid: str, p: np.ndarray, k_s: int, others: dict[str, np.ndarray]):
    spec = MissionSpec.build(mission, vehicles=(vid,), tasks=(), horizon=(len(p) - 1) * mission.ts,
                             fixed_positions=others, start_step=k_s, home=False)
    return {k: r for k, r in spec.robustness_by_spec({vid: p}).items()
            if k.split(".")[0] in ("ws", "obs", "dis")}


#: wall budgets no loaded machine exhausts: these tests check what a replan returns, not how
#: fast (the budgets and deadlines are tested with explicit deadlines below; the speed is
#: measured by bench/replan_bench.py)
UNHURRIED = {"single_budget": 60.0, "attrition_budget": 120.0, "milp_time_limit": 60.0}


@pytest.fixture(scope="module")
def replanner(turbine_plan) -> Replanner:
    r = Replanner(turbine_plan.mission, ReplanSettings(**UNHURRIED))
    r.prepare(turbine_plan.mission.vehicle_ids)
    return r


def _request(plan, vid: str, k_s: int, state: DroneState, refs=None) -> ReplanRequest:
    refs = refs or _refs(plan)
    route = route_units(plan.assignment[vid])
    units = task_units(plan.mission)
    done = [u for u in route if (w := service_window(units[u], refs[vid].p, plan.mission.ts))
            and w[1] < k_s]
    return ReplanRequest(vid, state, k_s, refs, route, done)


def test_rejoin_from_a_perturbed_state(turbine_plan, replanner):
    """1.3 m off and moving away: continuous at t_s, relaxed limits, back on the plan at t̂,
    safe against the others, and the whole formula φ (eq. 2) holds again."""
    plan = turbine_plan
    m = plan.mission
    ts = m.ts
    vid, k_s = _transit(plan)
    ref = plan.trajectories[vid]
    out = _outward(ref.p[k_s])
    state = DroneState(ref.p[k_s] + 1.3 * out, ref.v[k_s] + 0.4 * out, 0.5 * out, k_s * ts)
    res = replanner.replan(_request(plan, vid, k_s, state))
    assert res.result == "rejoined", res.attempts
    traj = res.trajectory
    k_e = int(round(res.rejoin_time / ts))
    assert k_s < k_e <= len(ref.t) - 1
    # the past is untouched, the splice starts exactly at the predicted state (no jump)
    assert np.array_equal(traj.p[:k_s], ref.p[:k_s])
    assert traj.p[k_s] == pytest.approx(state.p, abs=TOL)
    assert traj.v[k_s] == pytest.approx(state.v, abs=TOL)
    assert traj.a[k_s] == pytest.approx(state.a, abs=TOL)
    # eq. 5 dynamics through the window and into the rejoin sample; relaxed limits
    assert _dynamics_ok(traj, k_s, k_e, ts)
    assert _within(traj, k_s, k_e, m.vehicle(vid).replan_limits)
    # rejoined: from t̂ on the samples are the plan's (position, velocity, acceleration)
    assert np.allclose(traj.p[k_e:], ref.p[k_e:], atol=1e-3)
    assert np.array_equal(traj.v[k_e + 1:], ref.v[k_e + 1:])
    assert np.array_equal(traj.a[k_e:], ref.a[k_e:])
    assert traj.v[k_e] == pytest.approx(ref.v[k_e], abs=1e-3)
    # safe against the others' plans (exact robustness, recomputed here)
    others = {o: tr.p for o, tr in plan.trajectories.items() if o != vid}
    safety = _safety(m, vid, traj.p[k_s:k_e + 1], k_s, others)
    assert safety and min(safety.values()) > 0, safety
    assert res.safety == pytest.approx(safety, abs=1e-9)
    # and the mission formula holds on the spliced fleet
    fleet = {o: tr.p for o, tr in plan.trajectories.items()}
    fleet[vid] = traj.p
    assert MissionSpec.build(m).robustness(fleet) > 0


def test_a_replan_that_would_endanger_another_drone_is_refused(turbine_plan):
    """Another drone now flies exactly this drone's planned path: every rejoin would meet it,
    the exact dis check refuses them all, and the drone holds (brakes to rest and hovers)."""
    plan = turbine_plan
    m = plan.mission
    ts = m.ts
    vid, k_s = _transit(plan)
    ref = plan.trajectories[vid]
    other = next(o for o in m.vehicle_ids if o != vid)
    refs = _refs(plan)
    o = refs[other]
    p = o.p.copy()
    p[k_s:] = ref.p[k_s:]
    refs[other] = VehicleTrajectory(other, o.t, p, o.v, o.a, o.yaw)
    out = _outward(ref.p[k_s])
    state = DroneState(ref.p[k_s] + 1.3 * out, ref.v[k_s] + 0.4 * out, np.zeros(3), k_s * ts)
    strict = Replanner(m, ReplanSettings(rest_of_mission=False, **UNHURRIED))
    res = strict.replan(_request(plan, vid, k_s, state, refs))
    assert res.result == "hold" and not res.accepted
    # a rejoin the optimiser did find (converged, the final state met) was refused by the exact
    # dis check, and so was the minimum-jerk fallback
    assert any(("Solve_Succeeded" in a or "Solved_To_Acceptable_Level" in a)
               and f"unsafe dis.{vid}.{other}" in a for a in res.attempts), res.attempts
    assert any(a.startswith("minimum-jerk rejoin at") and f"unsafe dis.{vid}.{other}" in a
               for a in res.attempts), res.attempts
    traj = res.trajectory
    lim = m.vehicle(vid).replan_limits
    assert traj.p[k_s] == pytest.approx(state.p) and traj.v[k_s] == pytest.approx(state.v)
    assert _dynamics_ok(traj, k_s, len(traj.t) - 1, ts)
    assert _within(traj, k_s, len(traj.t) - 1, lim)
    stop = k_s + int(np.ceil(np.abs(state.v / lim.acceleration.hi).max() / ts)) + 1
    assert np.allclose(traj.v[stop:], 0.0) and np.allclose(traj.p[stop:], traj.p[stop])
    assert np.linalg.norm(traj.p[stop] - state.p) < 0.5


def test_rest_of_mission_when_no_rejoin_is_tried(turbine_plan):
    """Without a rejoin anchor the rest of the drone's mission is replanned: its remaining tasks
    and home over [t_s, T_N], continuous at t_s, safe, within the relaxed limits."""
    plan = turbine_plan
    m = plan.mission
    ts = m.ts
    vid, k_s = _transit(plan)
    ref = plan.trajectories[vid]
    out = _outward(ref.p[k_s])
    state = DroneState(ref.p[k_s] + 1.0 * out, ref.v[k_s], np.zeros(3), k_s * ts)
    rp = Replanner(m, ReplanSettings(max_anchors=0, **UNHURRIED))
    req = _request(plan, vid, k_s, state)
    res = rp.replan(req)
    assert res.result == "rest_of_mission" and res.accepted and res.rejoin_time is None
    traj = res.trajectory
    n = m.timing.steps
    assert traj.p[k_s] == pytest.approx(state.p, abs=TOL)
    assert _dynamics_ok(traj, k_s, n, ts)
    assert _within(traj, k_s, n, m.vehicle(vid).replan_limits)
    units = task_units(m)
    left = [u for u in req.route if u not in req.done]
    assert left, "the drone has tasks left after the transit"
    others = {o: tr.p for o, tr in plan.trajectories.items() if o != vid}
    spec = MissionSpec.build(m, vehicles=(vid,), tasks=tuple({units[u].task for u in left}),
                             horizon=(n - k_s) * ts, fixed_positions=others, start_step=k_s)
    by_spec = spec.robustness_by_spec({vid: traj.p[k_s:n + 1]})
    for u in left:
        name = f"{'tr' if units[u].kind == 'target' else 'bla'}.{u}"
        assert by_spec[name] > 0, (name, by_spec)
    assert by_spec[f"hm.{vid}"] > 0
    assert min(r for k, r in by_spec.items() if k.split(".")[0] in ("ws", "obs", "dis")) > 0
    assert res.visits and {v.side_id or v.task_id for v in res.visits} >= set(left)


def test_reassignment_after_a_loss(turbine_plan, replanner):
    """A drone lost mid-mission: the survivors take its tasks from their states at t_s without
    stopping; every task left is either served (exact ρ > 0) or dropped with a reason."""
    plan = turbine_plan
    m = plan.mission
    ts = m.ts
    units = task_units(m)
    lost = "uav3"
    k_s = int(round(4.0 / ts))
    refs = _refs(plan)
    done = [u for vid, tr in refs.items() for u in route_units(plan.assignment[vid])
            if (w := service_window(units[u], tr.p, ts)) and w[0] + 25 < k_s]
    survivors = [v for v in m.vehicle_ids if v != lost]
    states = {s: reference_state(refs[s], k_s) for s in survivors}
    req = AttritionRequest({lost: refs[lost].p[k_s - 30]}, survivors, states, k_s, refs, done)
    res = replanner.reassign(req)
    assert res.accepted, res.message
    left = [u for u in units if u not in done]
    lost_left = [u for u in route_units(plan.assignment[lost]) if u not in done]
    assert lost_left and set(left) == set(res.remaining) | set(res.dropped)
    assert all(reason for reason in res.dropped.values())
    n = m.timing.steps
    for s in survivors:
        traj = res.trajectories[s]
        assert np.array_equal(traj.p[:k_s], refs[s].p[:k_s])
        for name in ("p", "v", "a"):
            assert getattr(traj, name)[k_s] == pytest.approx(getattr(states[s], name), abs=TOL)
        assert _dynamics_ok(traj, k_s, n, ts)
        assert _within(traj, k_s, n, m.vehicle(s).replan_limits)
    positions = {s: res.trajectories[s].p[k_s:n + 1] for s in survivors}
    kept_tasks = tuple({units[u].task for u in res.remaining})
    spec = MissionSpec.build(
        m.model_copy(update={"blades": tuple(
            b.model_copy(update={"sides": tuple(x for x in b.sides if x.id in res.remaining)})
            if any(x.id in res.remaining for x in b.sides) else b for b in m.blades)}),
        vehicles=tuple(survivors), tasks=kept_tasks, horizon=(n - k_s) * ts,
        fixed_positions={lost: refs[lost].p[k_s - 30][None]}, start_step=k_s)
    by_spec = spec.robustness_by_spec(positions)
    for u in res.remaining:
        name = f"{'tr' if units[u].kind == 'target' else 'bla'}.{u}"
        assert by_spec[name] > 0, (name, by_spec)
    for k, r in by_spec.items():
        if k.split(".")[0] in ("ws", "obs", "dis", "hm"):
            assert r > 0, (k, r)
    # the lost drone's tasks that were kept are in the survivors' routes
    routed = {u for r in res.routes.values() for u in r}
    assert set(lost_left) - set(res.dropped) <= routed


def test_reassignment_drops_what_no_survivor_may_do(turbine_plan, replanner):
    """Both lidar drones lost: the blade sides are dropped, with the capability as the reason."""
    plan = turbine_plan
    m = plan.mission
    ts = m.ts
    k_s = int(round(2.0 / ts))
    refs = _refs(plan)
    survivors = [v for v in m.vehicle_ids if "lidar" not in m.vehicle(v).capabilities]
    lost = {v: refs[v].p[k_s] for v in m.vehicle_ids if v not in survivors}
    assert survivors and lost
    states = {s: reference_state(refs[s], k_s) for s in survivors}
    res = replanner.reassign(AttritionRequest(lost, survivors, states, k_s, refs, ()))
    sides = [s.id for b in m.blades for s in b.sides]
    assert sides and set(sides) <= set(res.dropped)
    for side in sides:
        assert "capabilities ['lidar']" in res.dropped[side]
    assert not set(sides) & set(res.remaining)


# ---- deadlines, fallback, autopilot caps, latency model, solver API (issue 13 §3) -----------

import time  # noqa: E402

from planning.optimizer import StateGuess, TrajectoryOptimizer  # noqa: E402
from planning.replan import AutopilotLimits, LatencyModel  # noqa: E402


def _pushed(plan, offset=1.2, dv=0.5):
    m = plan.mission
    vid, k_s = _transit(plan)
    ref = plan.trajectories[vid]
    out = _outward(ref.p[k_s])
    return vid, k_s, DroneState(ref.p[k_s] + offset * out, ref.v[k_s] + dv * out, np.zeros(3),
                                k_s * m.ts)


def test_a_missed_deadline_still_returns_the_checked_minimum_jerk_rejoin(turbine_plan,
                                                                        replanner):
    """A deadline already past: no solver runs, and the correction is the minimum-jerk rejoin,
    continuous at the splice, within the limits, rejoining the plan, safe (exact)."""
    plan = turbine_plan
    m = plan.mission
    ts = m.ts
    vid, k_s, state = _pushed(plan)
    req = _request(plan, vid, k_s, state)
    req.deadline = time.perf_counter() - 1.0
    res = replanner.replan(req)
    assert res.accepted and res.result == "rejoined" and res.method == "min_jerk"
    assert res.solve_time == 0.0
    traj, ref = res.trajectory, plan.trajectories[vid]
    k_e = int(round(res.rejoin_time / ts))
    assert traj.p[k_s] == pytest.approx(state.p) and traj.v[k_s] == pytest.approx(state.v)
    assert _dynamics_ok(traj, k_s, k_e, ts)
    assert _within(traj, k_s, k_e, m.vehicle(vid).replan_limits)
    assert np.allclose(traj.p[k_e:], ref.p[k_e:], atol=1e-6)
    others = {o: tr.p for o, tr in plan.trajectories.items() if o != vid}
    safety = _safety(m, vid, traj.p[k_s:k_e + 1], k_s, others)
    assert min(safety.values()) > 0 and res.safety == pytest.approx(safety, abs=1e-9)


def test_the_solver_is_stopped_at_its_deadline_and_the_best_feasible_iterate_kept(turbine):
    """TrajectoryOptimizer.solve(deadline=...): IPOPT stops at the first iteration past it and
    returns the best dynamically feasible iterate it saw."""
    opt = TrajectoryOptimizer(turbine)
    from planning.assignment import assign_tasks
    from planning.optimizer import warm_start

    sol = opt.solve(warm_start(turbine, assign_tasks(turbine)), deadline=time.perf_counter())
    assert sol.status == "Stopped_At_Deadline" and not sol.success
    assert sol.iterations <= 1
    for vid in opt.vehicle_ids:
        assert np.allclose(sol.p[vid][1:], sol.p[vid][:-1] + turbine.ts * sol.v[vid][:-1]
                           + 0.5 * turbine.ts ** 2 * sol.a[vid][:-1], atol=1e-9)


def test_replans_keep_the_autopilot_caps(turbine_plan, replanner):
    """Relaxed limits capped by the vehicle's autopilot (e.g. MPC_Z_VEL_MAX_DN): no sample of
    the correction exceeds min(relaxed, cap), the horizontal caps on ‖(x, y)‖."""
    plan = turbine_plan
    m = plan.mission
    vid, k_s, state = _pushed(plan)
    caps = AutopilotLimits(horizontal_speed=2.0, up_speed=1.5, down_speed=0.6,
                           horizontal_accel=3.0, up_accel=2.0, down_accel=1.5)
    req = _request(plan, vid, k_s, state)
    req.caps = caps
    res = replanner.replan(req)
    assert res.accepted
    capped = caps.cap(m.vehicle(vid).replan_limits)
    assert res.limits == capped
    assert capped.velocity.lo[2] == -0.6 and capped.velocity.hi[0] == pytest.approx(2 / np.sqrt(2))
    end = int(round(res.rejoin_time / m.ts)) if res.rejoin_time else len(res.trajectory.t) - 1
    assert _within(res.trajectory, k_s, end, capped)
    v = res.trajectory.v[k_s:end + 1]
    assert np.all(np.linalg.norm(v[:, :2], axis=1) <= caps.horizontal_speed + 1e-6)


def test_hold_brakes_within_asymmetric_limits(turbine_plan, replanner):
    plan = turbine_plan
    m = plan.mission
    vid, k_s, _state = _pushed(plan)
    lim = AutopilotLimits(2.0, 2.0, 1.0, 3.0, 2.0, 0.5).cap(m.vehicle(vid).replan_limits)
    state = DroneState(plan.trajectories[vid].p[k_s], np.array([0.8, -0.5, -0.9]), np.zeros(3))
    traj = replanner.hold_trajectory(plan.trajectories[vid], k_s, state, lim)
    assert _dynamics_ok(traj, k_s, len(traj.t) - 1, m.ts)
    assert _within(traj, k_s, len(traj.t) - 1, lim)
    assert np.allclose(traj.v[-1], 0.0)


def test_latency_model_puts_the_splice_at_the_quantile_and_gives_a_deadline():
    lat = LatencyModel(prior={"single": 0.2}, window=20, min_samples=5)
    t = lat.splice("single", now=3.0, ts=0.05, wall_now=100.0)
    assert t.splice_time == pytest.approx(3.0 + 0.2 + 0.05 + 0.1) and t.splice_step == 67
    assert t.deadline == pytest.approx(100.0 + t.splice_time - 1.5 * 0.05 - 3.0)
    for x in [0.01] * 18 + [0.3, 0.4]:
        lat.observe("single", x)
    assert lat.quantile("single", 0.5) == pytest.approx(0.01)
    assert lat.quantile("single", 0.95) > 0.25  # the tail, not the median, sets the lead
    lat.observe("single", 0.2, hit_deadline=True)  # censored: recorded longer
    assert max(lat.samples("single")) == pytest.approx(0.4)
    assert lat.samples("single")[-1] == pytest.approx(0.3)
    fast = lat.splice("single", now=3.0, ts=0.05, speedup=4.0, wall_now=0.0)
    assert fast.lead > lat.splice("single", now=3.0, ts=0.05, wall_now=0.0).lead


def test_pins_fix_samples_and_activation_switches_tasks_without_rebuilding(turbine):
    """solve(pins=...) holds a₀ and a prefix exactly; solve(active=...) drops a task from the
    objective (one built solver serves any subset of its tasks)."""
    opt = TrajectoryOptimizer(turbine, vehicle_ids=["uav2"], task_ids=["T2", "B1_east"],
                              steps=60, fixed_ids=["uav1", "uav3"], home=False)
    assert opt.task_units == ("T2", "B1_east")
    start = np.asarray(turbine.vehicle("uav2").start)
    guess = {"uav2": StateGuess(np.repeat(start[None], 61, 0), np.zeros((61, 3)),
                                np.zeros((61, 3)))}
    fixed = {o: np.asarray(turbine.vehicle(o).start)[None] for o in ("uav1", "uav3")}
    a3 = np.array([0.3, -0.2, 0.1])
    # a prefix pinned at rest (k = 0..2) and the acceleration after it (continuity at a splice)
    pins = {"uav2": [(k, start, np.zeros(3), np.zeros(3)) for k in range(3)]
            + [(3, start, np.zeros(3), a3)]}
    sol = opt.solve(guess, fixed_positions=fixed, pins=pins, active=["T2"])
    assert np.allclose(sol.p["uav2"][:4], start) and np.allclose(sol.v["uav2"][:4], 0.0)
    assert sol.a["uav2"][3] == pytest.approx(a3)
    assert opt.active_units(["T2"]) == {"T2"} and opt.active_units(None) == {"T2", "B1_east"}
    x = opt.last_solution_x
    on = opt.smooth_robustness(x, opt._params(fixed, 0, {"T2", "B1_east"}))
    off = opt.smooth_robustness(x, opt._params(fixed, 0, {"T2"}))
    assert off >= on  # the inactive side no longer pulls the soft-min down


def test_a_loss_at_two_seconds_drops_nothing_the_others_can_serve(turbine_plan, replanner):
    """Issue 13 §3: losing a drone at t = 2 s, the survivors keep every task one of them may
    serve (only capability drops), and satisfy them (exact ρ > 0)."""
    plan = turbine_plan
    m = plan.mission
    ts = m.ts
    refs = _refs(plan)
    for lost in m.vehicle_ids:
        k_s = int(round(2.3 / ts))
        survivors = [v for v in m.vehicle_ids if v != lost]
        states = {s: reference_state(refs[s], k_s) for s in survivors}
        res = replanner.reassign(AttritionRequest({lost: refs[lost].p[40]}, survivors, states,
                                                  k_s, refs, (), deadline=time.perf_counter()
                                                  + 30.0))
        assert res.accepted, res.message
        for unit, why in res.dropped.items():
            assert "capabilities" in why, (lost, unit, why)
        assert not res.at_risk, (lost, res.at_risk)


def test_a_drone_pushed_too_close_to_another_is_moved_away_not_held(turbine_plan, replanner):
    """The state at the splice already violates the separation (pushed within Γ of another
    drone): no trajectory can have ρ_dis > 0 from there, but holding next to the other drone is
    worse than moving away. The correction is accepted as recovering: the distance never
    shrinks by more than ReplanSettings.recovery_slack below its value at the splice and exceeds
    Γ after ReplanSettings.recovery_time."""
    plan = turbine_plan
    m = plan.mission
    ts = m.ts
    vid, k_s = _transit(plan)
    refs = _refs(plan)
    ref = refs[vid]
    other = min((o for o in m.vehicle_ids if o != vid),
                key=lambda o: np.linalg.norm(refs[o].p[k_s] - ref.p[k_s]))
    gamma = m.safety.separation
    q = refs[other].p[k_s]
    away = (ref.p[k_s] - q) / np.linalg.norm(ref.p[k_s] - q)
    state = DroneState(q + 0.8 * gamma * away, ref.v[k_s], np.zeros(3), k_s * ts)
    res = replanner.replan(_request(plan, vid, k_s, state, refs))
    assert res.accepted, res.attempts
    assert f"dis.{vid}.{other}" in res.recovering and res.safe
    end = int(round(res.rejoin_time / ts)) if res.rejoin_time else len(res.trajectory.t) - 1
    d = np.linalg.norm(res.trajectory.p[k_s:end + 1] - _window(refs[other].p, k_s, end), axis=1)
    r = int(round(replanner.settings.recovery_time / ts))
    assert d[0] == pytest.approx(0.8 * gamma, abs=1e-6)
    slack = replanner.settings.recovery_slack
    assert np.all(d[:r + 1] >= d[0] - slack - 1e-9) and np.all(d[r:] > gamma)


def _window(p: np.ndarray, k0: int, k1: int) -> np.ndarray:
    idx = np.minimum(np.arange(k0, k1 + 1), len(p) - 1)
    return p[idx]
