"""``executor fly`` / ``executor dry-run`` on bad input: one line naming file and field, exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest
from fly_support import mission_on_ports, out_and_back_plan, taskless

from executor.cli import main
from planning.plan_io import write_plan


@pytest.fixture
def plan_file(tmp_path: Path) -> Path:
    return write_plan(out_and_back_plan(mission_on_ports(16295)), tmp_path / "plan.mcap")


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_unreadable_plan(tmp_path: Path, capsys) -> None:
    assert main(["fly", str(tmp_path / "nope.mcap")]) == 2
    assert f"{tmp_path / 'nope.mcap'}: cannot read" in _err(capsys)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    assert main(["fly", str(bad)]) == 2
    assert str(bad) in _err(capsys)


def test_unknown_vehicle_in_connect(plan_file: Path, capsys) -> None:
    assert main(["fly", str(plan_file), "--connect", "uav9=udpin://127.0.0.1:1"]) == 2
    line = _err(capsys)
    assert "--connect" in line and "'uav9'" in line and "uav1" in line


def test_bad_url_in_connect(plan_file: Path, capsys) -> None:
    assert main(["fly", str(plan_file), "--connect", "uav1=http://x:1"]) == 2
    line = _err(capsys)
    assert "--connect uav1" in line and "unknown scheme" in line


def test_dry_run_faults_file_missing(plan_file: Path, capsys) -> None:
    assert main(["dry-run", str(plan_file), "--faults", "uav2=/nonexistent.yaml"]) == 2
    assert "--faults" in _err(capsys)


def test_dry_run_flies_the_plan_file_and_exits_0_when_satisfied(tmp_path: Path,
                                                                 capsys) -> None:
    """The zero-setup path: mocks from the plan, fly, stop them; a flight that satisfies its
    specification (a mission without tasks, flown by hover plans) ends SATISFIED, exit 0."""
    plan = out_and_back_plan(taskless(mission_on_ports(16296)))
    path = write_plan(plan, tmp_path / "plan.mcap")
    log = tmp_path / "flight.mcap"
    code = main(["dry-run", str(path), "--speedup", "5", "--no-tui", "--log", str(log)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "OK (done)" in out and log.exists()
    assert "verdict: SATISFIED" in out
    assert out.count("mock end state:") == 3 and "armed," not in out.replace("disarmed,", "")


def test_dry_run_of_a_violated_flight_exits_1(tmp_path: Path, capsys) -> None:
    """The same hover plans on the wind-turbine mission do not serve a single task: the flight
    is flown and landed fine, but VIOLATES its specification: exit 1 (README, K6)."""
    plan = out_and_back_plan(mission_on_ports(16296))
    path = write_plan(plan, tmp_path / "plan.mcap")
    log = tmp_path / "flight.mcap"
    code = main(["dry-run", str(path), "--speedup", "5", "--no-tui", "--log", str(log)])
    out = capsys.readouterr().out
    assert code == 1, out
    assert "OK (done)" in out  # the flight itself went fine
    assert "verdict: VIOLATED" in out and "0/11 tasks done" in out
