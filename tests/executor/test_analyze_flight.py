"""``executor analyze`` on a real dry-run flight log, whole and cut short (SIGKILL-like)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from executor.analysis import analyze_file, flown_tracks
from executor.cli import main
from executor.flightlog import read_flight_log
from planning.plan_io import write_plan
from planning.specs import MissionSpec

BASE_PORT = 16420


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory, turbine_plan) -> Path:
    """The wind-turbine plan flown by three mock PX4 vehicles at x4 (no disturbance)."""
    tmp = tmp_path_factory.mktemp("flight")
    mission = turbine_plan.mission
    vehicles = tuple(v.model_copy(update={"url": f"udpin://127.0.0.1:{BASE_PORT + i}"})
                     for i, v in enumerate(mission.vehicles))
    plan = dataclasses.replace(turbine_plan,
                               mission=mission.model_copy(update={"vehicles": vehicles}))
    plan_path = write_plan(plan, tmp / "plan.mcap")
    log_path = tmp / "flight.mcap"
    rc = main(["dry-run", str(plan_path), "--speedup", "4", "--log", str(log_path),
               "--no-tui", "--no-monitor"])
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
