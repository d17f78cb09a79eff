"""One definition of who served a task (planning.task_service), as the STL formula judges it."""

from __future__ import annotations

import numpy as np
import pytest

from planning.mission import builtin_scenario, load_mission
from planning.specs import MissionSpec
from planning.task_service import GridResampler, ServiceTracker, served_units, task_service


@pytest.fixture(scope="module")
def mission():
    return load_mission(builtin_scenario("wind_turbine"))


def _away(mission, vid: str) -> np.ndarray:
    return np.asarray(mission.vehicle(vid).start, float)


def _tracks(mission, n: int, fill: dict) -> dict[str, np.ndarray]:
    """Every drone at its start for n samples, then ``fill[vid] = [(k0, k1, point)]``."""
    out = {}
    for vid in mission.vehicle_ids:
        p = np.tile(_away(mission, vid), (n, 1))
        for k0, k1, point in fill.get(vid, []):
            p[k0:k1] = point
        out[vid] = p
    return out


def test_first_to_complete_not_longest_stay(mission) -> None:
    """The monitor said uav1 served T1 while analyze credited uav2's longer, later stay."""
    target = mission.targets[0]
    a, b = mission.capable_vehicles(target.requires)[:2]
    need = int(round(target.dwell / mission.ts)) + 1  # samples of □_[0, n_ins]
    n = mission.timing.steps + 1
    tracks = _tracks(mission, n, {a: [(10, 10 + need, target.center)],
                                  b: [(60, 60 + 3 * need, target.center)]})
    row = next(r for r in task_service(mission, tracks) if r.task_id == target.id)
    assert row.vehicle == a and row.done
    assert row.start == pytest.approx(10 * mission.ts)
    assert row.done_at == pytest.approx((10 + need - 1) * mission.ts)
    assert row.duration == pytest.approx((need - 1) * mission.ts)


def test_one_sample_short_is_not_served_and_agrees_with_the_formula(mission) -> None:
    target = mission.targets[0]
    vid = mission.capable_vehicles(target.requires)[0]
    need = int(round(target.dwell / mission.ts)) + 1
    n = mission.timing.steps + 1
    spec = MissionSpec.build(mission)
    for samples, served in ((need - 1, False), (need, True)):
        tracks = _tracks(mission, n, {vid: [(30, 30 + samples, target.center)]})
        row = next(r for r in task_service(mission, tracks) if r.task_id == target.id)
        rho = spec.robustness_by_spec(tracks)[f"tr.{target.id}"]
        assert row.done is served and (rho > 0) is served
        assert row.vehicle == vid  # not served: the longest attempt is still shown
        assert row.duration == pytest.approx((samples - 1) * mission.ts)


def test_blade_side_needs_one_continuous_run(mission) -> None:
    blade = mission.blades[0]
    side = blade.sides[0]
    vid = mission.capable_vehicles(blade.requires)[0]
    inside = np.asarray(side.coverage.center, float)
    d = (inside - np.asarray(side.surface_point)) @ np.asarray(side.normal)
    inside = inside + (sum(blade.band) / 2 - d) * np.asarray(side.normal)  # mid band
    need = int(round(blade.sweep_time / mission.ts)) + 1
    n = mission.timing.steps + 1
    half = need // 2 + 2  # two pieces, together longer than the sweep, with a gap
    tracks = _tracks(mission, n, {vid: [(20, 20 + half, inside), (20 + half + 3,
                                                                   20 + 2 * half + 3, inside)]})
    row = next(r for r in task_service(mission, tracks) if r.side_id == side.id)
    assert not row.done
    assert MissionSpec.build(mission).robustness_by_spec(tracks)[f"bla.{side.id}"] < 0
    tracks = _tracks(mission, n, {vid: [(20, 20 + need, inside)]})
    row = next(r for r in task_service(mission, tracks) if r.side_id == side.id)
    assert row.done and row.vehicle == vid


def test_incremental_equals_batch_on_the_plan(mission, turbine_plan) -> None:
    """The monitor's way (samples at other times, interleaved) gives the same rows."""
    batch = task_service(mission, turbine_plan.trajectories)
    assert all(r.done for r in batch)
    tracker = ServiceTracker(mission)
    done_events = []
    tracker._on_done = lambda vid, unit, t: done_events.append((unit, vid, t))
    # statuses at 30 Hz, offset from the grid, interleaved between vehicles
    times = np.arange(0.013, mission.horizon + 0.05, 1 / 30)
    for t in times:
        for vid, tr in turbine_plan.trajectories.items():
            p = [np.interp(t, tr.t, tr.p[:, j]) for j in range(3)]
            tracker.update(vid, float(t), p)
    inc = tracker.results()
    assert [(r.unit, r.vehicle) for r in inc] == [(r.unit, r.vehicle) for r in batch]
    for r_inc, r_batch in zip(inc, batch, strict=True):
        assert r_inc.done_at == pytest.approx(r_batch.done_at, abs=2 * mission.ts)
    assert served_units(inc).keys() == {u for u, _v, _t in done_events}


def test_grid_resampler_matches_numpy_interp() -> None:
    rs = GridResampler(0.05, last_k=40)
    t = np.sort(np.random.default_rng(1).uniform(0.01, 2.1, 70))
    p = np.column_stack([np.sin(t), np.cos(t), t])
    got = {}
    for ti, pi in zip(t, p, strict=True):
        for k, pk in rs.add(float(ti), pi):
            got[k] = pk
    last = int(np.floor(t[-1] / 0.05 + 1e-9))
    assert sorted(got) == list(range(min(last, 40) + 1))
    grid = np.arange(len(got)) * 0.05
    expected = np.column_stack([np.interp(grid, t, p[:, j]) for j in range(3)])
    np.testing.assert_allclose(np.array([got[k] for k in sorted(got)]), expected, atol=1e-12)
    assert rs.add(float(t[-1]), p[-1]) == []  # not later: ignored
