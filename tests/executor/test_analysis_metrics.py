"""Safety and task-service metrics on hand-made tracks with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from executor.analysis.analysis import task_service
from executor.analysis.metrics import (
    acceleration_from_velocity,
    best_fit_lag,
    box_signed_distance,
    limit_use,
    mutual_distances,
    obstacle_clearances,
    sweep_standoffs,
    tracking_errors,
)
from planning.mission import Box, builtin_scenario, load_mission
from planning.trajectory import TaskVisit, VehicleTrajectory


@pytest.fixture(scope="module")
def mission():
    return load_mission(builtin_scenario("wind_turbine"))


def _track(vid: str, p: np.ndarray, ts: float = 0.05) -> VehicleTrajectory:
    t = np.arange(len(p)) * ts
    v = np.gradient(p, ts, axis=0)
    a = np.gradient(v, ts, axis=0)
    return VehicleTrajectory(vid, t, p, v, a, np.zeros(len(p)))


def test_box_signed_distance_inside_outside() -> None:
    box = Box(min=(0, 0, 0), max=(2, 2, 2))
    pts = np.array([[1, 1, 1], [3, 1, 1], [3, 3, 1], [0.2, 1, 1]], dtype=float)
    np.testing.assert_allclose(box_signed_distance(pts, box), [-1.0, 1.0, np.sqrt(2), -0.2])


def test_mutual_distance_minimum_and_time(mission) -> None:
    n = 41
    s = np.linspace(0, 1, n)
    a = np.column_stack([-2 + 2 * s, np.full(n, -3.0), np.ones(n)])
    b = np.column_stack([2 - 1.5 * s, np.full(n, -3.0), np.ones(n)])  # closest at the end
    tracks = {"uav1": _track("uav1", a), "uav3": _track("uav3", b)}
    (pair,) = mutual_distances(mission, tracks)
    assert pair.vehicles == ("uav1", "uav3")
    assert pair.minimum == pytest.approx(0.5)
    assert pair.time == pytest.approx(2.0)
    assert not pair.ok


def test_obstacle_clearance_negative_inside(mission) -> None:
    tower = next(o for o in mission.obstacles if o.id == "tower")
    c = tower.center
    p = np.vstack([c + [3.0, 0, 0], c])  # outside, then at the centre
    clear = [x for x in obstacle_clearances(mission, {"uav1": _track("uav1", p)})
             if x.obstacle_id == "tower"][0]
    assert clear.minimum == pytest.approx(-float(np.min(tower.size)) / 2)
    assert clear.time == pytest.approx(0.05)
    assert not clear.ok


def test_sweep_standoff_band(mission) -> None:
    blade = mission.blades[0]
    side = blade.sides[0]
    n = np.asarray(side.normal)
    base = np.asarray(side.surface_point)
    p = np.array([base + n * d for d in (2.0, 2.5, 3.0, 4.0)])
    visit = TaskVisit(blade.id, "blade", 0.0, 0.0, 0.1, side_id=side.id)
    (sweep,) = sweep_standoffs(mission, {"uav2": _track("uav2", p)}, {"uav2": [visit]})
    assert (sweep.minimum, sweep.maximum) == pytest.approx((2.0, 3.0))
    assert sweep.ok
    visit_long = TaskVisit(blade.id, "blade", 0.0, 0.0, 0.15, side_id=side.id)
    (sweep,) = sweep_standoffs(mission, {"uav2": _track("uav2", p)}, {"uav2": [visit_long]})
    assert sweep.maximum == pytest.approx(4.0) and not sweep.ok



def test_sweep_standoff_over_the_sweep_flown_after_a_replan(mission) -> None:
    """Regression (demo, round 3): uav3 was replanned before its B1_west sweep and swept it
    1.5 s earlier than planned; the stand-off row measured the plan's window, where uav3 had
    already left the band, and said VIOLATED next to bla.B1_west = +0.56 (satisfied). The row
    now measures the sweep the drone flew (the task service's run), else the plan's window."""
    from planning.task_service import TaskService

    blade = mission.blades[0]
    side = blade.sides[0]
    n = np.asarray(side.normal)
    base = np.asarray(side.surface_point)
    # in the band (2.5 m) for samples 0..3 (0.00-0.15 s), then 5 m out (outside the band)
    p = np.array([base + n * d for d in (2.5, 2.5, 2.5, 2.5, 5.0, 5.0, 5.0)])
    planned = TaskVisit(blade.id, "blade", 0.2, 0.2, 0.3, side_id=side.id)
    tracks = {"uav3": _track("uav3", p)}
    (sweep,) = sweep_standoffs(mission, tracks, {"uav3": [planned]})
    assert sweep.window == "planned" and not sweep.ok  # the plan's window: out of the band
    served = TaskService(blade.id, side.id, 0.15, "uav3", 0.0, 0.15, done_at=0.15)
    (sweep,) = sweep_standoffs(mission, tracks, {"uav3": [planned]}, [served])
    assert sweep.window == "flown" and sweep.ok
    assert (sweep.start, sweep.end) == pytest.approx((0.0, 0.15))
    assert (sweep.minimum, sweep.maximum) == pytest.approx((2.5, 2.5))
    # served by another drone, or not served: the plan's window
    other = TaskService(blade.id, side.id, 0.15, "uav2", 0.0, 0.15, done_at=0.15)
    not_done = TaskService(blade.id, side.id, 0.15, "uav3", 0.0, 0.15)
    for service in ([other], [not_done]):
        (sweep,) = sweep_standoffs(mission, tracks, {"uav3": [planned]}, service)
        assert sweep.window == "planned" and not sweep.ok

def test_limits_and_tracking(mission) -> None:
    ts = 0.05
    t = np.arange(21) * ts
    p = np.column_stack([0.9 * t, np.zeros_like(t), np.ones_like(t)])  # 0.9 m/s along x
    tr = VehicleTrajectory("uav1", t, p, np.tile([0.9, 0.0, 0.0], (21, 1)), np.zeros((21, 3)),
                           np.zeros(21))
    (use,) = limit_use(mission, {"uav1": tr})
    assert use.max_speed == pytest.approx((0.9, 0.0, 0.0))
    assert use.ok and use.within_bounds
    fast = VehicleTrajectory("uav1", t, p, np.tile([0.0, 0.8, 0.0], (21, 1)), np.zeros((21, 3)),
                             np.zeros(21))
    assert not limit_use(mission, {"uav1": fast})[0].ok  # 0.8 > 0.7 m/s on y
    shifted = VehicleTrajectory("uav1", t, p + [0.0, 0.3, 0.4], tr.v, tr.a, tr.yaw)
    (err,) = tracking_errors({"uav1": shifted}, {"uav1": tr})
    assert err.rms == pytest.approx(0.5) and err.maximum == pytest.approx(0.5)
    assert err.median == pytest.approx(0.5) and err.axis_max == pytest.approx((0.0, 0.3, 0.4))


def _vertical(vz: float, n: int = 41, ts: float = 0.05) -> VehicleTrajectory:
    t = np.arange(n) * ts
    p = np.column_stack([np.zeros(n), np.zeros(n), 5.0 + vz * t])
    return VehicleTrajectory("uav1", t, p, np.tile([0.0, 0.0, vz], (n, 1)), np.zeros((n, 3)),
                             np.zeros(n))


def test_vertical_speed_against_asymmetric_bounds(mission) -> None:
    """Climb is checked against hi_z and descent against lo_z, not max|v| vs max(|lo|, hi)."""
    vehicle = mission.vehicle("uav1")
    limits = vehicle.limits.model_copy(update={"velocity": vehicle.limits.velocity.model_copy(
        update={"min": (-1.0, -0.7, -0.5), "max": (1.0, 0.7, 1.5)})})
    asym = mission.model_copy(update={"vehicles": (
        vehicle.model_copy(update={"limits": limits}), *mission.vehicles[1:])})
    down = limit_use(asym, {"uav1": _vertical(-0.8)})[0]  # descending 0.8 > 0.5 allowed
    assert down.speed_min[2] == pytest.approx(-0.8) and not down.ok
    assert down.speed_use == pytest.approx(0.8 / 0.5)
    up = limit_use(asym, {"uav1": _vertical(1.2)})[0]  # climbing 1.2 < 1.5
    assert up.ok and up.within_bounds


def test_limit_tolerance_comes_from_the_tracking_error(mission) -> None:
    """A 1e-6 overshoot of a plan is not a violation (IPOPT's tolerance); a flight may exceed a
    bound by what the position loop asks to catch up its largest tracking error, no more."""
    plan_overshoot = _vertical(1.0 + 1e-6)
    assert limit_use(mission, {"uav1": plan_overshoot})[0].ok  # bound hi_z = 1.0
    flown = _vertical(1.08)
    assert not limit_use(mission, {"uav1": flown})[0].ok  # no tracking error: violated
    ref = _vertical(1.0)
    (track,) = tracking_errors({"uav1": flown}, {"uav1": ref})
    assert track.axis_max[2] == pytest.approx(0.08 * 2.0)  # 0.08 m/s over 2 s
    use = limit_use(mission, {"uav1": flown}, {"uav1": track})[0]
    assert use.ok and not use.within_bounds
    assert use.speed_tolerance[2] == pytest.approx(1e-4 + 1.0 * 0.16)
    assert not limit_use(mission, {"uav1": _vertical(1.3)}, {"uav1": track})[0].ok


def test_best_fit_lag_and_heading(mission) -> None:
    ts = 0.05
    t = np.arange(201) * ts
    ref_p = np.column_stack([np.sin(0.6 * t) * 3, np.cos(0.4 * t) * 2, 5 + 0.1 * t])
    ref_yaw = 0.5 * np.sin(0.3 * t)
    ref = VehicleTrajectory("uav1", t, ref_p, np.gradient(ref_p, ts, axis=0),
                            np.zeros_like(ref_p), ref_yaw)
    lag = 0.37
    lagged = np.column_stack([np.interp(t - lag, t, ref_p[:, j]) for j in range(3)])
    yaw = ref_yaw + np.radians(np.where(t > 2.5, 20.0, 5.0))
    flown = VehicleTrajectory("uav1", t, lagged, ref.v, ref.a, yaw)
    assert best_fit_lag(flown, ref) == pytest.approx(lag, abs=0.005)
    assert best_fit_lag(ref, ref) == pytest.approx(0.0, abs=0.002)
    (track,) = tracking_errors({"uav1": flown}, {"uav1": ref})
    assert track.lag == pytest.approx(lag, abs=0.005)
    assert track.heading_max_deg == pytest.approx(20.0, abs=1e-6)
    assert track.heading_median_deg == pytest.approx(20.0, abs=1e-6)  # 3/4 of the time at 20°
    hover = VehicleTrajectory("uav1", t, np.tile([1.0, 2.0, 3.0], (201, 1)), np.zeros((201, 3)),
                              np.zeros((201, 3)), np.zeros(201))
    assert best_fit_lag(hover, hover) is None  # a shift of a still reference is not observable


def test_acceleration_from_velocity_constant() -> None:
    t = np.linspace(0, 2, 61)
    v = np.column_stack([1.5 * t, -0.5 * t, np.zeros_like(t)])
    a = acceleration_from_velocity(t, v)
    np.testing.assert_allclose(a[5:-5], np.tile([1.5, -0.5, 0.0], (51, 1)), atol=1e-9)


def test_task_service_longest_run(mission) -> None:
    target = mission.targets[0]
    vid = mission.capable_vehicles(target.requires)[0]
    inside = target.center
    outside = target.hi + 1.0
    # 10 samples inside, 3 outside, 25 inside (1.2 s with 25 samples at 0.05 s)
    p = np.vstack([np.tile(inside, (10, 1)), np.tile(outside, (3, 1)), np.tile(inside, (25, 1))])
    services = task_service(mission, {vid: _track(vid, p)})
    svc = next(s for s in services if s.task_id == target.id)
    assert svc.vehicle == vid
    assert svc.start == pytest.approx(13 * 0.05)
    assert svc.duration == pytest.approx(24 * 0.05)
    assert svc.done
    sides = [s for s in services if s.side_id is not None]
    assert sides and not any(s.done for s in sides)  # never near the blade
