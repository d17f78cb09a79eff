"""`executor plan`: exit codes, --json, output checked first, quiet solvers, help text."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from executor.cli.main import build_parser, main
from planning.mission import builtin_scenario, load_mission, mission_to_dict


def test_plan_json(tmp_path, capfd, turbine_plan):
    out = tmp_path / "plan.mcap"
    rc = main(["plan", str(builtin_scenario("wind_turbine")), "-o", str(out), "--json"])
    captured = capfd.readouterr()
    data = json.loads(captured.out)
    assert rc == 0 and out.exists()
    assert data["feasible"] is True and data["robustness"] > 0
    assert set(data["times_s"]) >= {"milp", "build", "solve", "total"}
    assert set(data["assignment"]) == {"uav1", "uav2", "uav3"}
    for key in ("specs", "iterations", "max_speed", "max_accel"):
        assert key in data
    assert all(len(v) == 3 for v in data["max_speed"].values())
    # ρ̃ next to ρ and eq. 5; the MILP's status, gap and bound
    assert data["margin"] <= data["smooth_robustness"] <= data["robustness"]
    assert data["eq5"]["met"] is True
    assert data["milp"]["status"] == "optimal" and data["milp"]["bound"] is not None
    served = {u for units in data["served"].values() for u in units}
    assert not data["unserved"] and "T1" in served and "B1_east" in served


def test_solver_banners_stay_off_without_verbose(tmp_path):
    """Regression: the HiGHS banner appeared in the middle of the plan output. A
    fresh process (the banner is printed once per process) shows neither solver's banner."""
    out = tmp_path / "plan.mcap"
    res = subprocess.run([sys.executable, "-m", "executor", "plan",
                          str(builtin_scenario("wind_turbine")), "-o", str(out), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    for banner in ("Running HiGHS", "This is Ipopt", "Ipopt is released", "EXIT:"):
        assert banner not in res.stdout and banner not in res.stderr
    assert "SATISFIED" in res.stdout and "ρ̃" in res.stdout and "MILP optimal" in res.stdout


def test_bad_mission_exit_2(tmp_path, capfd):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nworld: 3\n")
    out = tmp_path / "plan.mcap"
    rc = main(["plan", str(bad), "-o", str(out)])
    err = capfd.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "bad.yaml" in err
    assert not out.exists()


@pytest.mark.parametrize("target", ["dir", "/proc/nope/plan.mcap"])
def test_output_path_checked_before_planning(tmp_path, capfd, target):
    """Regression: `-o DIR` and `-o /proc/nope/x` were tracebacks after seconds of
    planning; now exit 2 and one line naming --output, before any planning."""
    out = str(tmp_path) if target == "dir" else target
    rc = main(["plan", str(builtin_scenario("wind_turbine")), "-o", out])
    captured = capfd.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "--output" in lines[0] and out in lines[0]
    assert "Traceback" not in captured.err and "MILP" not in captured.out


def test_help_says_which_weighting_is_the_default(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["plan", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "Default (neither flag): eq. 5" in text
    assert "--quiet" in text and "--verbose" in text


def test_infeasible_json_says_what_is_assigned_and_what_is_served(tmp_path, capfd, turbine):
    """Regression: the JSON of an infeasible plan listed every target as assigned;
    it now also says which tasks are served (exact ρ > 0) and which are not, with their ρ."""
    data = mission_to_dict(turbine)
    near = next(t for t in data["targets"] if t["id"] == "T2")
    far = {"id": "T_far", "min": [2.6, 2.4, 4.4], "max": [3.8, 3.4, 5.6], "dwell": 1.0}
    data["targets"] = [near, far]
    data["blades"] = []
    data["timing"] = {"ts": 0.05, "horizon": 6.0, "home_hold": 1.0}
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(data))
    load_mission(mission)
    out = tmp_path / "plan.mcap"
    rc = main(["plan", str(mission), "-o", str(out), "--json", "--quiet"])
    report = json.loads(capfd.readouterr().out)
    assert rc == 1 and not out.exists() and report["output"] is None
    assigned = {t for ids in report["assignment"].values() for t in ids}
    served = {t for ids in report["served"].values() for t in ids}
    assert "T_far" in assigned and "T_far" not in served
    assert report["unserved"]["T_far"] <= 0
    assert "tr.T_far" in report["failing_specs"]
