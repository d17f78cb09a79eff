"""``executor analyze`` on plans ``fly`` would refuse, and on a flight whose simulation slipped."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from executor.analysis.analysis import AnalysisError, analyze_file
from executor.cli.main import main
from planning.plan_io import write_plan
from planning.trajectory import VehicleTrajectory


def _with_trajectory(plan, vid: str, traj: VehicleTrajectory):
    return replace(plan, trajectories={**plan.trajectories, vid: traj})


def _one_error_line(capsys) -> str:
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1, err
    return err[0]


def test_the_shipped_plan_is_not_refused(tmp_path: Path, turbine_plan) -> None:
    path = write_plan(turbine_plan, tmp_path / "plan.mcap")
    a = analyze_file(path)
    assert a.refusals == [] and a.satisfied


def test_plan_whose_time_runs_backwards_is_refused_in_one_line(tmp_path: Path, turbine_plan,
                                                              capsys) -> None:
    tr = turbine_plan.trajectories["uav2"]
    t = tr.t.copy()
    t[40], t[41] = t[41], t[40]
    bad = _with_trajectory(turbine_plan, "uav2", VehicleTrajectory("uav2", t, tr.p, tr.v, tr.a,
                                                                   tr.yaw))
    path = write_plan(bad, tmp_path / "plan.mcap")
    with pytest.raises(AnalysisError, match="time does not increase"):
        analyze_file(path)
    assert main(["analyze", str(path)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"executor analyze: error: {path}: ") and "uav2" in line, line


def test_plan_with_an_empty_trajectory_is_bad_input(tmp_path: Path, turbine_plan,
                                                    capsys) -> None:
    empty = VehicleTrajectory("uav1", np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)),
                              np.zeros((0, 3)), np.zeros(0))
    path = write_plan(_with_trajectory(turbine_plan, "uav1", empty), tmp_path / "plan.mcap")
    assert main(["analyze", str(path)]) == 2
    assert "uav1" in _one_error_line(capsys)


def test_plan_marked_infeasible_is_a_violation_that_names_the_refusal(tmp_path: Path,
                                                                     turbine_plan,
                                                                     capsys) -> None:
    path = write_plan(replace(turbine_plan, feasible=False), tmp_path / "plan.mcap")
    a = analyze_file(path)
    assert not a.satisfied and a.verdict == "VIOLATED"
    assert any("not marked feasible" in r for r in a.refusals)
    assert main(["analyze", str(path)]) == 1
    assert "fly would refuse this plan" in capsys.readouterr().out


def _flight_with_slip(path: Path, plan, slip: str | None) -> Path:
    from executor.log.flightlog import FlightLogWriter
    from vehicles.state import VehicleState

    mission = plan.mission
    with FlightLogWriter(path) as w:
        w.meta(mission=mission.name, vehicles=mission.vehicle_ids)
        w.plan(plan)
        w.event("mission_start", "go", t_mission=0.0, clock_offset=0.0)
        for k in range(mission.timing.steps + 1):
            t = k * mission.ts
            for vid, tr in plan.trajectories.items():
                w.state(vid, VehicleState(vid, position=tr.p[k], velocity=tr.v[k],
                                          mode="OFFBOARD", armed=True), t)
            if slip is not None and k == 40:
                w.event("statustext", f"uav3: {slip}", level="warning", vehicle="uav3",
                        t_mission=t)
    return path


@pytest.mark.parametrize("text", ["SIM_SLIP speedup 4 behind 2.10 s",
                                  "sys 3 cannot keep up with speedup 4.0; slipping"])
def test_a_slipping_simulation_is_named_in_the_verdict(tmp_path: Path, turbine_plan, text,
                                                       capsys) -> None:
    path = _flight_with_slip(tmp_path / "flight.mcap", turbine_plan, text)
    a = analyze_file(path)
    assert a.slipped == {"uav3": text} and not a.measured
    assert "not a measurement" in a.slip_note() and "uav3" in a.slip_note()
    assert main(["analyze", str(path)]) == 1  # satisfied, but not a measurement
    out = capsys.readouterr().out
    assert "not a measurement" in out and "uav3" in out
    from executor.analysis.verdict import flight_verdict

    v = flight_verdict(path)
    assert v.analysis is not None and v.analysis.slipped


def test_a_flight_that_kept_its_speedup_is_a_measurement(tmp_path: Path, turbine_plan) -> None:
    a = analyze_file(_flight_with_slip(tmp_path / "flight.mcap", turbine_plan, None))
    assert a.measured and a.slipped == {} and a.satisfied


def test_the_landing_separation_event_is_shown(tmp_path: Path, turbine_plan, capsys) -> None:
    # the flight's event at the end of the bring-down (executor.flight.separated)
    path2 = _flight_with_separation(tmp_path / "sep2.mcap", turbine_plan)
    a = analyze_file(path2)
    assert a.landing_separation is not None and a.landing_separation["min_m"] == 0.8
    assert a.landing_separation["ok"] is False
    assert main(["analyze", str(path2)]) in (0, 1)
    out = capsys.readouterr().out
    assert "landing: least separation 0.80 m (uav1–uav2 at t = 14.20 s)" in out
    assert "closer than Γ_dis" in out


def _flight_with_separation(path: Path, plan) -> Path:
    from executor.log.flightlog import FlightLogWriter
    from vehicles.state import VehicleState

    mission = plan.mission
    with FlightLogWriter(path) as w:
        w.meta(mission=mission.name, vehicles=mission.vehicle_ids)
        w.plan(plan)
        w.event("mission_start", "go", t_mission=0.0, clock_offset=0.0)
        for k in range(mission.timing.steps + 1):
            for vid, tr in plan.trajectories.items():
                w.state(vid, VehicleState(vid, position=tr.p[k], velocity=tr.v[k],
                                          mode="OFFBOARD", armed=True), k * mission.ts)
        w.event("landing_separation", "landing separation: least 0.80 m (uav1–uav2 at t = "
                "14.20 s); Γ_dis 1 m: closer than Γ_dis", level="error", separation=1.0,
                min_m=0.8, ok=False, vehicles=list(mission.vehicle_ids),
                pairs=[{"a": "uav1", "b": "uav2", "min_m": 0.8, "clock": 20.2, "t": 14.2},
                       {"a": "uav1", "b": "uav3", "min_m": 2.1, "clock": 19.0, "t": 13.0}])
    return path


def test_a_slip_before_the_mission_does_not_touch_the_verdict(tmp_path: Path,
                                                              turbine_plan) -> None:
    from executor.analysis.analysis import simulation_slips
    from executor.log.flightlog import read_flight_log

    path = _flight_with_slip(tmp_path / "flight.mcap", turbine_plan, None)
    log = read_flight_log(path)
    from executor.log.flightlog import FlightEvent

    log.events.append(FlightEvent(-3.0, "statustext", "warning", "uav2",
                                  "uav2: SIM_SLIP speedup 4 behind 0.80 s"))
    assert simulation_slips(log, turbine_plan.mission.horizon) == {}
    assert simulation_slips(log) == {"uav2": "SIM_SLIP speedup 4 behind 0.80 s"}
