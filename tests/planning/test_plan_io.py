"""plan.mcap round-trips, is atomic, and bad files give one-line PlanFileErrors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planning import plan_io
from planning.plan_io import PlanFileError, read_plan, write_plan


def test_round_trip(tmp_path, turbine_plan):
    path = write_plan(turbine_plan, tmp_path / "plan.mcap")
    back = read_plan(path)
    assert back.mission == turbine_plan.mission
    assert back.feasible == turbine_plan.feasible
    assert back.robustness == pytest.approx(turbine_plan.robustness)
    assert back.specs == pytest.approx(turbine_plan.specs)
    assert set(back.trajectories) == set(turbine_plan.trajectories)
    for vid, tr in turbine_plan.trajectories.items():
        other = back.trajectories[vid]
        for name in ("t", "p", "v", "a", "yaw"):
            assert np.array_equal(getattr(other, name), getattr(tr, name)), (vid, name)
    assert back.assignment == turbine_plan.assignment
    assert back.stats["times_s"] == pytest.approx(turbine_plan.stats["times_s"])
    # ρ̃ next to ρ, and the MILP's status / gap / bound, in the plan file
    assert back.stats["smooth_robustness"] == pytest.approx(
        turbine_plan.stats["smooth_robustness"])
    assert back.stats["eq5"] == turbine_plan.stats["eq5"]
    for key in ("status", "objective", "bound", "gap", "nodes"):
        assert back.stats["milp"][key] == pytest.approx(turbine_plan.stats["milp"][key])


def test_foxglove_channels(tmp_path, turbine_plan):
    from mcap.reader import make_reader

    path = write_plan(turbine_plan, tmp_path / "plan.mcap")
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: c.message_encoding for c in summary.channels.values()}
    schemas = {s.name for s in summary.schemas.values()}
    assert topics[plan_io.SCENE_TOPIC] == "protobuf"
    assert topics[plan_io.MISSION_TOPIC] == "json"
    assert "foxglove.SceneUpdate" in schemas and "foxglove.PoseInFrame" in schemas
    for vid in turbine_plan.trajectories:
        assert plan_io.TRAJECTORY_PREFIX + vid in topics
        assert plan_io.POSE_PREFIX + vid in topics


def test_truncated_and_foreign_files(tmp_path, turbine_plan):
    good = write_plan(turbine_plan, tmp_path / "plan.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(PlanFileError) as err:
        read_plan(cut)
    assert "\n" not in str(err.value) and "cut.mcap" in str(err.value)
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(PlanFileError, match="not an MCAP"):
        read_plan(text)
    with pytest.raises(PlanFileError, match="cannot read"):
        read_plan(tmp_path / "missing.mcap")


def test_not_a_plan(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/other", "json", sid)
        w.add_message(cid, 0, json.dumps({}).encode(), 0)
        w.finish()
    with pytest.raises(PlanFileError, match="not a plan"):
        read_plan(path)


def test_write_is_atomic(tmp_path, turbine_plan, monkeypatch):
    target = tmp_path / "plan.mcap"

    def boom(writer, plan, poses=True, log_time_offset_ns=0):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(plan_io, "write_plan_channels", boom)
    with pytest.raises(RuntimeError):
        write_plan(turbine_plan, target)
    assert list(tmp_path.iterdir()) == []
