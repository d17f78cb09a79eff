"""`executor plan`: exit codes, --json, nothing written for bad input."""

from __future__ import annotations

import json

from executor.cli import main
from planning.mission import builtin_scenario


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


def test_bad_mission_exit_2(tmp_path, capfd):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nworld: 3\n")
    out = tmp_path / "plan.mcap"
    rc = main(["plan", str(bad), "-o", str(out)])
    err = capfd.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "bad.yaml" in err
    assert not out.exists()
