"""``executor analyze`` on plans and files: numbers equal the STL engine's, figures are real."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from executor.analysis import AnalysisError, analyze_file, analyze_plan, analyze_tracks
from executor.report import write_html, write_plots
from planning.plan_io import write_plan
from planning.specs import MissionSpec
from planning.trajectory import VehicleTrajectory


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory, turbine_plan) -> Path:
    path = tmp_path_factory.mktemp("analyze") / "plan.mcap"
    write_plan(turbine_plan, path)
    return path


def test_plan_analysis_equals_stl_engine(turbine_plan) -> None:
    analysis = analyze_plan(turbine_plan, "plan")
    spec = MissionSpec.build(turbine_plan.mission)
    positions = {vid: tr.p for vid, tr in turbine_plan.trajectories.items()}
    assert analysis.robustness == pytest.approx(spec.robustness(positions), abs=1e-12)
    by_spec = spec.robustness_by_spec(positions)
    assert {s.name: s.flown for s in analysis.specs} == pytest.approx(by_spec, abs=1e-12)
    assert analysis.weighted_robustness == pytest.approx(
        spec.robustness(positions, weighted=True), abs=1e-12)
    assert not analysis.truncated and analysis.satisfied
    assert all(t.done for t in analysis.tasks)


def test_truncated_tracks_are_reported(turbine_plan) -> None:
    mission = turbine_plan.mission
    half = {vid: VehicleTrajectory(vid, tr.t[:120], tr.p[:120], tr.v[:120], tr.a[:120],
                                   tr.yaw[:120]) for vid, tr in turbine_plan.trajectories.items()}
    analysis = analyze_tracks(mission, half, dict(turbine_plan.trajectories),
                              turbine_plan.assignment, source="half", kind="flight")
    assert analysis.truncated
    assert analysis.horizon_flown == pytest.approx(119 * mission.ts)
    assert not analysis.satisfied
    # the home specs cannot hold: nobody is home half way through
    assert any(s.category == "hm" and s.flown < 0 for s in analysis.specs)


def test_perturbed_flight_loses_margin(turbine_plan) -> None:
    """A drone pushed 3 m sideways at one instant violates its specs; the time is found."""
    mission = turbine_plan.mission
    flown = {vid: VehicleTrajectory(vid, tr.t, tr.p.copy(), tr.v, tr.a, tr.yaw)
             for vid, tr in turbine_plan.trajectories.items()}
    vid = mission.vehicle_ids[0]
    flown[vid].p[100:110] += np.array([0.0, 0.0, 30.0])  # out of the workspace
    analysis = analyze_tracks(mission, flown, dict(turbine_plan.trajectories),
                              turbine_plan.assignment, source="pushed", kind="flight")
    ws = next(s for s in analysis.specs if s.name == f"ws.{vid}")
    assert ws.flown < -20
    assert 100 * mission.ts <= ws.worst_time <= 109 * mission.ts
    assert ws.planned > 0
    track = next(t for t in analysis.safety.tracking if t.vehicle_id == vid)
    assert track.maximum == pytest.approx(30.0)


def test_figures_and_html_written(tmp_path: Path, turbine_plan) -> None:
    analysis = analyze_plan(turbine_plan, "plan")
    figures = write_plots(analysis, tmp_path / "plots")
    names = {p.name for p in figures}
    assert {"scene.png", "mutual_distance.png", "blade_distance.png", "robustness.png"} <= names
    for vid in turbine_plan.mission.vehicle_ids:
        assert f"kinematics_{vid}.png" in names
    for fig in figures:
        assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.stat().st_size > 10_000
    page = write_html(analysis, tmp_path / "report.html", figures).read_text()
    assert page.count("data:image/png;base64,") == len(figures)
    assert "tr.T1" in page


def test_cli_json_on_plan(plan_file: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "executor", "analyze", str(plan_file), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["kind"] == "plan" and report["satisfied"] is True
    assert report["robustness"] > 0
    assert set(report["specs"]) >= {"ws.uav1", "tr.T1", "bla.B1_east", "hm.uav3"}


def test_not_a_flight_log(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not mcap")
    with pytest.raises(AnalysisError, match="junk.mcap: not a flight log"):
        analyze_file(junk)
    proc = subprocess.run([sys.executable, "-m", "executor", "analyze", str(junk)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "junk.mcap" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def _analyze(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "executor", "analyze", *args],
                          capture_output=True, text=True, timeout=120)


def _one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_output_paths_are_checked_before_any_work(tmp_path: Path, plan_file: Path) -> None:
    _one_line_error(_analyze(str(tmp_path)), str(tmp_path), "directory")
    existing = tmp_path / "figures"
    existing.write_text("not a folder")
    _one_line_error(_analyze(str(plan_file), "--plots", str(existing)), "--plots",
                    "not a directory")
    missing = tmp_path / "nope" / "report.html"
    _one_line_error(_analyze(str(plan_file), "--html", str(missing)), "--html",
                    "does not exist")
    assert not (tmp_path / "nope").exists()


def test_html_alone_writes_only_the_page(tmp_path: Path, plan_file: Path) -> None:
    page = tmp_path / "report.html"
    proc = _analyze(str(plan_file), "--html", str(page), "--json")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]
    assert page.read_text().count("data:image/png;base64,") >= 5
    report = json.loads(proc.stdout)
    assert report["plots"] == [] and report["html"] == str(page)


def test_smooth_robustness_next_to_exact(turbine_plan) -> None:
    analysis = analyze_plan(turbine_plan, "plan")
    spec = MissionSpec.build(turbine_plan.mission)
    positions = {vid: tr.p for vid, tr in turbine_plan.trajectories.items()}
    assert analysis.smooth_robustness == pytest.approx(
        spec.smooth_robustness(positions), abs=1e-12)
    assert analysis.smooth_robustness <= analysis.robustness + 1e-9  # ρ̃ ≤ ρ (sound)
    assert analysis.to_json()["smooth_robustness"] == pytest.approx(analysis.smooth_robustness)


def _log_with_states(path: Path, plan, times: list[float]) -> Path:
    from executor.flightlog import FlightLogWriter
    from vehicles.state import VehicleState

    with FlightLogWriter(path) as w:
        w.meta(mission=plan.mission.name, vehicles=plan.mission.vehicle_ids)
        w.plan(plan)
        w.event("mission_start", "go", t_mission=0.0, clock_offset=0.0)
        for t in times:
            for vid, tr in plan.trajectories.items():
                k = min(max(int(round(t / plan.mission.ts)), 0), len(tr.t) - 1)
                w.state(vid, VehicleState(vid, position=tr.p[k], velocity=tr.v[k],
                                          mode="OFFBOARD", armed=True), t)
    return path


def test_time_running_backwards_is_refused(tmp_path: Path, turbine_plan) -> None:
    """A log whose executor clock steps back is not a log as written: exit 2, one line."""
    ts = turbine_plan.mission.ts
    n = turbine_plan.mission.timing.steps
    forward = [k * ts for k in range(n + 1)]
    backwards = forward[:100] + [t - 2.0 for t in forward[100:]]
    good = _log_with_states(tmp_path / "good.mcap", turbine_plan, forward)
    assert analyze_file(good).satisfied
    bad = _log_with_states(tmp_path / "bad.mcap", turbine_plan, backwards)
    with pytest.raises(AnalysisError, match="time runs backwards"):
        analyze_file(bad)
    _one_line_error(_analyze(str(bad)), "bad.mcap", "time runs backwards",
                    "/vehicles/uav1/state")
    # records of two threads a few milliseconds out of order are not "backwards"
    jitter = list(forward)
    for i in range(10, len(jitter) - 1, 17):
        jitter[i], jitter[i + 1] = jitter[i + 1], jitter[i]
    assert analyze_file(_log_with_states(tmp_path / "jitter.mcap", turbine_plan,
                                         jitter)).satisfied


def test_tracking_against_plan_and_setpoints_when_they_differ(tmp_path: Path,
                                                              turbine_plan) -> None:
    """A flight streamed 0.3 s ahead of the plan (a time lead) and flown exactly as streamed:
    against the plan it is 0.3 s ahead (lag -0.3 s), against the setpoints it has no lag."""
    from executor.flightlog import FlightLogWriter
    from vehicles.state import VehicleState

    mission = turbine_plan.mission
    ts, n = mission.ts, mission.timing.steps
    lead = 0.3
    path = tmp_path / "lead.mcap"
    with FlightLogWriter(path) as w:
        w.meta(mission=mission.name, vehicles=mission.vehicle_ids)
        w.plan(turbine_plan)
        w.event("mission_start", "go", t_mission=0.0, clock_offset=0.0)
        for k in range(n + 1):
            t = k * ts
            for vid, tr in turbine_plan.trajectories.items():
                p = np.array([np.interp(t + lead, tr.t, tr.p[:, j]) for j in range(3)])
                enu = np.concatenate([p, np.zeros(6), [np.interp(t + lead, tr.t, tr.yaw)]])
                w.setpoint(vid, k, t, "mission", enu, enu)
                w.state(vid, VehicleState(vid, position=p, velocity=tr.v[k], mode="OFFBOARD",
                                          armed=True), t)
    analysis = analyze_file(path)
    assert analysis.setpoints_differ
    for plan_tr, sp_tr in zip(analysis.safety.tracking, analysis.safety.tracking_setpoints,
                              strict=True):
        assert plan_tr.lag == pytest.approx(-lead, abs=0.02)
        assert sp_tr.lag == pytest.approx(0.0, abs=0.02) and sp_tr.maximum < 1e-6
    proc = _analyze(str(path))
    assert "against the plan" in proc.stdout and "against the setpoints" in proc.stdout
