"""Mission files: the built-in scenarios load; bad files fail with one line naming the field."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from planning.mission import (
    MissionError,
    builtin_scenario,
    load_mission,
    mission_from_dict,
    mission_to_dict,
)

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.yaml"))


@pytest.fixture(scope="module")
def raw() -> dict:
    return yaml.safe_load(builtin_scenario("wind_turbine").read_text())


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_builtin_scenarios_load(path: Path) -> None:
    mission = load_mission(path)
    assert mission.vehicles
    assert mission.timing.steps * mission.ts == pytest.approx(mission.horizon)


def test_wind_turbine_matches_paper_table(raw: dict) -> None:
    m = mission_from_dict(raw)
    assert len(m.vehicles) == 3
    assert len(m.targets) == 9
    assert len(m.blades) == 1 and len(m.blades[0].sides) == 2
    assert (m.ts, m.horizon) == (0.05, 13.0)
    assert m.safety.separation == 1.0 and m.safety.replan_threshold == 1.0
    assert (m.planner.smoothing, m.planner.margin) == (10.0, 0.2)
    blade = m.blades[0]
    assert (blade.standoff, blade.margin, blade.sweep_time) == (2.5, 1.0, 1.5)
    assert all(t.dwell == 1.0 for t in m.targets)
    for v in m.vehicles:
        assert v.limits.velocity.max == (1.0, 0.7, 1.0)
        assert v.limits.acceleration.max == (1.0, 0.7, 1.0)
        assert v.replan_limits.velocity.max == (2.0, 2.0, 2.0)
        assert v.replan_limits.acceleration.max == (5.0, 5.0, 5.0)
    w = m.weights
    assert w is not None
    assert (w.tr, w.bla, w.ws, w.hm, w.obs, w.dis) == (1, 1, 2, 1, 4, 3)
    # Coordination is needed: no drone may serve every task.
    tasks = [*m.targets, *m.blades]
    assert all(not all(v.can_serve(t.requires) for t in tasks) for v in m.vehicles)


def test_round_trip_through_plain_data(raw: dict) -> None:
    m = mission_from_dict(raw)
    assert mission_from_dict(mission_to_dict(m)) == m


def _broken(raw: dict, edit) -> dict:
    data = copy.deepcopy(raw)
    edit(data)
    return data


CASES = [
    ("unknown key", lambda d: d["vehicles"][0].update(colour="red"),
     "vehicles[0].colour", "unknown key"),
    ("negative ts", lambda d: d["timing"].update(ts=-0.05), "timing.ts", "greater than 0"),
    ("limit sign", lambda d: d["vehicles"][1]["limits"].update(
        velocity={"min": [1, -1, -1], "max": [1, 1, 1]}),
     "vehicles[1].limits.velocity", "min[0]=1.0 must be negative"),
    ("target outside", lambda d: d["targets"][2].update(max=[50.0, 0.5, 4.0]),
     "targets[2] (T3)", "not inside the workspace"),
    ("home in obstacle", lambda d: d["vehicles"][0].update(
        start=[0.0, 0.0, 1.0], home={"min": [-0.5, -0.5, 0.0], "max": [0.5, 0.5, 2.0]}),
     "vehicles[0].start", "inside obstacle 'tower'"),
    ("unreachable capability", lambda d: d["targets"][0].update(requires=["thermal"]),
     "targets[0].requires", "unreachable"),
    ("inverted box", lambda d: d["obstacles"][0].update(min=[1.0, -0.3, 0.0]),
     "obstacles[0]", "must be below"),
    ("start outside home", lambda d: d["vehicles"][2].update(start=[3.5, -3.0, 1.0]),
     "vehicles[2].start", "not inside the home box"),
    ("horizon not multiple", lambda d: d["timing"].update(horizon=13.01),
     "timing", "whole number"),
]


@pytest.mark.parametrize(("name", "edit", "field", "problem"), CASES, ids=[c[0] for c in CASES])
def test_bad_mission_names_field(raw: dict, name: str, edit, field: str, problem: str) -> None:
    with pytest.raises(MissionError) as info:
        mission_from_dict(_broken(raw, edit), "m.yaml")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"m.yaml: {field}"), message
    assert problem in message


def test_invalid_yaml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nworld: [unclosed\n")
    with pytest.raises(MissionError, match=r"bad\.yaml: line \d+: invalid YAML"):
        load_mission(bad)
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path / "nope.yaml")


def test_cli_bad_mission_exits_2(tmp_path: Path, raw: dict) -> None:
    """The plan command reports a bad mission on one line of stderr with exit code 2."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_broken(raw, lambda d: d["targets"][0].update(dwell=-1))))
    out = tmp_path / "plan.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "executor", "plan", str(bad), "-o", str(out)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "bad.yaml: targets[0].dwell" in lines[0]
    assert not out.exists()
