"""``executor analyze`` on plans and files: numbers equal the STL engine's, figures are real."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from executor.analysis.analysis import AnalysisError, analyze_file, analyze_plan, analyze_tracks
from executor.analysis.report import write_html, write_plots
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
    from executor.log.flightlog import FlightLogWriter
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
    from executor.log.flightlog import FlightLogWriter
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


def _drag_k(t: float, horizon: float) -> float:
    """The synthetic flight's drag estimate: 0.5 /s until the mission starts, then rising to
    1.0 /s at the horizon; 9.9 after it (records the analysis must not use)."""
    if t < 0:
        return 0.5
    return 0.5 + 0.5 * t / horizon if t <= horizon + 1e-9 else 9.9


def _lagging_flight(path: Path, plan, lag: float, interrupt_at: float | None = None) -> Path:
    """A flight log of ``plan`` flown exactly, ``lag`` s behind it (setpoints: the plan, with
    ψ̇), with 1 Hz drag records from 2 s before the mission to 3 s after it (residual lag
    falling from 0.3 s to 0.1 s; null, as the flight logs nan, before the start), and an
    operator interrupt at ``interrupt_at``."""
    from executor.log.flightlog import FlightLogWriter, drag_payload
    from vehicles.drag import DragEstimate
    from vehicles.state import VehicleState

    mission = plan.mission
    ts, n, horizon = mission.ts, mission.timing.steps, mission.horizon
    with FlightLogWriter(path) as w:
        w.meta(mission=mission.name, vehicles=mission.vehicle_ids)
        w.plan(plan)
        w.event("mission_start", "go", t_mission=0.0, clock_offset=0.0)
        drag_times = np.arange(-2.0, horizon + 3.0 + 1e-9, 1.0)
        j = 0
        for k in range(n + 1):
            t = k * ts
            for vid, tr in plan.trajectories.items():
                p = np.array([np.interp(t - lag, tr.t, tr.p[:, i]) for i in range(3)])
                v = np.array([np.interp(t - lag, tr.t, tr.v[:, i]) for i in range(3)])
                enu = np.concatenate([tr.p[k], tr.v[k], tr.a[k], [tr.yaw[k], 0.0]])
                w.setpoint(vid, k, t, "mission", enu, enu)
                w.state(vid, VehicleState(vid, position=p, velocity=v, mode="OFFBOARD",
                                          armed=True), t)
            while j < len(drag_times) and (drag_times[j] <= t or k == n):
                td = float(drag_times[j])
                residual = float("nan") if td < 0 else 0.3 - 0.2 * min(td / horizon, 1.0)
                for vid in plan.trajectories:
                    w.write_json(f"/vehicles/{vid}/drag", "stlfleet.DragEstimate",
                                 drag_payload(td, DragEstimate(_drag_k(td, horizon), residual,
                                                               max(0, int(td / ts)))))
                j += 1
            if interrupt_at is not None and abs(t - interrupt_at) < ts / 2:
                w.event("interrupt", "interrupt 1: hold, then land", level="warning",
                        t_mission=t)
    return path


def test_drag_estimate_reported_next_to_best_fit_lag(tmp_path: Path, turbine_plan) -> None:
    """Per vehicle: the flight's final drag k and the residual lag it measured (records within
    the mission only), next to the analysis's own best-fit lag, tracking and heading — in the
    analysis, --json, the text report and the HTML page."""
    mission = turbine_plan.mission
    horizon = mission.horizon
    path = _lagging_flight(tmp_path / "lag.mcap", turbine_plan, lag=0.2)
    analysis = analyze_file(path)
    assert [d.vehicle_id for d in analysis.drag] == sorted(mission.vehicle_ids)
    last = float(np.floor(horizon))  # the last record at or before the horizon
    lags = [0.3 - 0.2 * min(t / horizon, 1.0) for t in np.arange(0.0, last + 1e-9, 1.0)]
    for d in analysis.drag:
        assert d.k_initial == pytest.approx(0.5)  # as the mission started
        assert d.k_final == pytest.approx(_drag_k(last, horizon))  # not the 9.9 after it
        assert d.lag_final == pytest.approx(lags[-1])
        assert d.lag_median == pytest.approx(float(np.median(lags)))
        assert d.records == len(lags) and d.samples == int(last / mission.ts)
    for tr in analysis.safety.tracking:
        assert tr.lag == pytest.approx(0.2, abs=0.02)
    report = analysis.to_json()
    assert report["verdict"] in ("SATISFIED", "VIOLATED")
    row = report["vehicles"]["uav2"]
    assert row["drag_k"] == pytest.approx(_drag_k(last, horizon))
    assert row["drag_lag"] == pytest.approx(lags[-1])
    assert row["lag_best_fit"] == pytest.approx(0.2, abs=0.02)
    assert row["tracking_median"] is not None and row["tracking_max"] >= row["tracking_median"]
    assert 0 <= row["heading_median_deg"] <= row["heading_max_deg"]
    assert {d["vehicle_id"] for d in report["drag"]} == set(mission.vehicle_ids)
    json.dumps(report, allow_nan=False)
    proc = _analyze(str(path), "--html", str(tmp_path / "report.html"))
    assert proc.returncode in (0, 1), proc.stderr
    assert "Drag feed-forward" in proc.stdout and "best-fit lag" in proc.stdout
    page = (tmp_path / "report.html").read_text()
    assert "Drag feed-forward" in page and f"{_drag_k(last, horizon):.2f}" in page


def test_interrupted_flight_is_reported_interrupted(tmp_path: Path, turbine_plan) -> None:
    """An operator interrupt at t = 5 s: evaluated up to it, INTERRUPTED (not TRUNCATED) in the
    report's first line, in --json and the HTML page, exit 1 (a mission not flown to its end:
    no satisfied verdict, as executor.analysis.verdict treats it); the drag summary ends there
    too."""
    mission = turbine_plan.mission
    path = _lagging_flight(tmp_path / "int.mcap", turbine_plan, lag=0.0, interrupt_at=5.0)
    analysis = analyze_file(path)
    assert analysis.interrupted_at == pytest.approx(5.0)
    assert analysis.horizon_flown == pytest.approx(5.0)
    assert analysis.verdict == "INTERRUPTED" and not analysis.satisfied
    assert all(d.k_final == pytest.approx(_drag_k(5.0, mission.horizon)) for d in analysis.drag)
    proc = _analyze(str(path), "--html", str(tmp_path / "int.html"))
    assert proc.returncode == 1, proc.stderr
    first = proc.stdout.splitlines()[0]
    assert "INTERRUPTED at t = 5.00 s of" in first and "TRUNCATED" not in proc.stdout
    assert "evaluated up to t = 5.00 s" in proc.stdout
    assert "robustness so far" in proc.stdout
    assert "INTERRUPTED at t = 5.00 s" in (tmp_path / "int.html").read_text()
    proc = _analyze(str(path), "--json")
    assert proc.returncode == 1
    report = json.loads(proc.stdout)
    assert report["verdict"] == "INTERRUPTED" and report["interrupted_at_s"] == pytest.approx(5.0)
    assert report["satisfied"] is False
    # the verdict line after a flight says the same
    from executor.analysis.verdict import flight_verdict

    verdict = flight_verdict(path)
    assert verdict.satisfied is None and "INTERRUPTED at t = 5.00 s" in verdict.line
