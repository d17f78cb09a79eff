"""``executor analyze`` on a real dry-run flight log, whole and cut short (SIGKILL-like)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ports import free_block

from executor.analysis.analysis import analyze_file, flown_tracks
from executor.cli.main import main
from executor.log.flightlog import read_flight_log
from planning.plan_io import write_plan
from planning.specs import MissionSpec

# The mock's PX4 position estimate wanders 0.3-0.4 m (median) in hover, as real PX4's does
# (issue 15), and the airframe follows it: with it on, the flown path is the plan plus a random
# walk of that size, so no bound on its distance to the plan says anything about the flight
# path (measured with wander: median 0.23-0.41 m, max 0.51-0.69 m). Here the flight is what
# is measured (the analysis against the STL engine on a real log, and an undisturbed flight
# close to its plan), so wander is off and the tight bounds stay; the analysis of logs with
# wander is covered by test_live.py (wander on) and the tracking figures with wander by the
# flight's own tests. The drag estimate starts at the mock airframe's drag (1 /s, SIH_KDV), as
# the demo does, so the flight's residual lag can be compared with the analysis's.
MOCK_ARGS = ["--mock-arg=--realism-off=wander", "--drag-feedforward", "1.0"]


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory, turbine_plan) -> Path:
    """The wind-turbine plan flown by three mock PX4 vehicles at x4 (no disturbance, no
    estimator wander, drag feed-forward from k = 1 /s)."""
    tmp = tmp_path_factory.mktemp("flight")
    mission = turbine_plan.mission
    base = free_block(70)
    vehicles = tuple(v.model_copy(update={"url": f"udpin://127.0.0.1:{base + i}"})
                     for i, v in enumerate(mission.vehicles))
    plan = dataclasses.replace(turbine_plan,
                               mission=mission.model_copy(update={"vehicles": vehicles}))
    plan_path = write_plan(plan, tmp / "plan.mcap")
    log_path = tmp / "flight.mcap"
    rc = main(["dry-run", str(plan_path), "--speedup", "4", "--log", str(log_path),
               "--no-tui", "--no-monitor", *MOCK_ARGS])
    assert rc == 0
    return log_path


def test_flight_robustness_equals_stl_engine_on_logged_arrays(flight_log: Path) -> None:
    analysis = analyze_file(flight_log)
    assert analysis.kind == "flight" and not analysis.truncated
    log = read_flight_log(flight_log)
    mission = analysis.mission
    tracks = flown_tracks(mission, log)
    spec = MissionSpec.build(mission)
    positions = {vid: tracks[vid].p for vid in mission.vehicle_ids}
    assert analysis.robustness == pytest.approx(spec.robustness(positions), abs=1e-12)
    assert {s.name: s.flown for s in analysis.specs} == pytest.approx(
        spec.robustness_by_spec(positions), abs=1e-12)
    # the resampled track is the logged state interpolated on the mission grid
    vid = mission.vehicle_ids[0]
    raw = log.vehicles[vid]
    k = 100
    t = k * mission.ts
    expected = [np.interp(t, raw.t, raw.position[:, j]) for j in range(3)]
    np.testing.assert_allclose(tracks[vid].p[k], expected, atol=1e-9)
    # an undisturbed flight of a feasible plan satisfies the mission, close to the plan
    assert analysis.satisfied, [s.name for s in analysis.specs if s.flown <= 0]
    assert all(t.done for t in analysis.tasks)
    assert all(tr.maximum < 0.5 for tr in analysis.safety.tracking)
    # measured: median 0.06-0.11 m, max 0.27 m, best-fit lag 0.05 s (0.25-0.32 s without the
    # drag feed-forward); issue 15's figures: median <= 0.2 m, residual lag <= 0.1 s
    assert all(tr.median <= 0.2 for tr in analysis.safety.tracking)
    assert all(abs(tr.lag) <= 0.15 for tr in analysis.safety.tracking)


def test_flights_drag_estimate_is_reported(flight_log: Path) -> None:
    """analyze reports each vehicle's final drag k and the residual lag the flight measured
    (the log's /vehicles/<id>/drag records within the mission), next to its own best-fit lag;
    the two lag measurements agree."""
    analysis = analyze_file(flight_log)
    log = read_flight_log(flight_log)
    mission = analysis.mission
    fit = {t.vehicle_id: t.lag for t in analysis.safety.tracking}
    assert [d.vehicle_id for d in analysis.drag] == sorted(mission.vehicle_ids)
    for d in analysis.drag:
        v = log.vehicles[d.vehicle_id]
        within = (v.drag_t >= 0) & (v.drag_t <= mission.horizon)
        assert d.k_initial == pytest.approx(1.0)  # --drag-feedforward 1.0
        assert d.k_final == v.drag_k[within][-1]
        assert 0.5 <= d.k_final <= 1.5  # the mock airframe's drag is 1 /s
        assert d.samples > 0 and d.lag_median is not None
        assert abs(d.lag_median - fit[d.vehicle_id]) <= 0.1, (d, fit)
    report = analysis.to_json()
    drag = {d.vehicle_id: d for d in analysis.drag}
    for vid in mission.vehicle_ids:
        row = report["vehicles"][vid]
        assert row["drag_k"] == pytest.approx(drag[vid].k_final)
        assert row["drag_lag_median"] == pytest.approx(drag[vid].lag_median)
        assert row["lag_best_fit"] == pytest.approx(fit[vid])
        assert row["heading_max_deg"] >= row["heading_median_deg"] >= 0
    # setpoints as sent: 11 NED values, the yaw rate the plan's (NED: clockwise positive)
    vid = mission.vehicle_ids[0]
    v = log.vehicles[vid]
    assert v.setpoint_ned.shape[1] == 11
    mission_rows = np.array([p == "mission" for p in v.setpoint_phase])
    assert np.allclose(v.setpoint_ned[mission_rows, 10], -v.setpoint_yaw_rate[mission_rows],
                       atol=1e-9)
    assert np.max(np.abs(v.setpoint_yaw_rate[mission_rows])) > 0.05  # the plan turns


def test_truncated_log_is_analysed_up_to_its_end(flight_log: Path, tmp_path: Path) -> None:
    data = flight_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    analysis = analyze_file(cut)
    assert analysis.truncated
    assert 0 < analysis.horizon_flown < analysis.mission.horizon
    proc = subprocess.run([sys.executable, "-m", "executor", "analyze", str(cut), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr  # a truncated flight is not a satisfied mission
    report = json.loads(proc.stdout)
    assert report["truncated"] is True and report["satisfied"] is False
