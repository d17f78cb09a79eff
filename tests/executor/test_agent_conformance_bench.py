"""The conformance bench's agents mode, its plumbing without real SITL: the autopilots' mode
names, the plan copy with another ground-link-loss policy, and the verdict comparison and the
killed-station check of its summary (:mod:`conformance_agents`)."""

from __future__ import annotations

import sys
from pathlib import Path

from fly_support import mission_on_ports, out_and_back_plan, taskless

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import conformance as C  # noqa: E402
import conformance_agents as A  # noqa: E402

from planning.plan_io import read_plan, write_plan  # noqa: E402


def test_mode_names_as_the_autopilots_number_them() -> None:
    assert A.mode_name("ardupilot", 4) == "GUIDED" and A.mode_name("ardupilot", 9) == "LAND"
    assert A.mode_name("px4", 6 << 16) == "OFFBOARD"  # main mode 6
    assert A.mode_name("px4", (4 << 16) | (6 << 24)) == "LAND"  # AUTO, sub mode 6
    assert A.mode_name("px4", None) == "?"


def test_with_policy_keeps_the_trajectories_and_changes_only_the_policy(tmp_path: Path) -> None:
    plan = out_and_back_plan(taskless(mission_on_ports(20000)))
    path = write_plan(plan, tmp_path / "plan.mcap")
    own = plan.mission.safety.on_ground_link_loss
    assert A.with_policy(path, own) == path
    other = A.with_policy(path, "land" if own != "land" else "hold")
    assert other != path and other.exists()
    back = read_plan(other)
    assert back.mission.safety.on_ground_link_loss != own
    for vid, traj in plan.trajectories.items():
        assert (back.trajectories[vid].p == traj.p).all()


def _run(kind: str, verdict: str, *, safe: bool = True, policies: list[str] | None = None,
         policy: str | None = None, readable: bool = True) -> A.AgentRun:
    ends = {v: C.End(True, not safe and v == "uav1", "ON_GROUND") for v in ("uav1", "uav2")}
    r = C.Run(kind, 0, 1.0, report={"verdict": verdict, "robustness": 0.1}, ends=ends)
    ar = A.AgentRun(r, policy=policy)
    if policies is not None:
        ar.link_policies = {v: list(policies) for v in ends}
        ar.agent_reports = {v: ({"verdict": "SATISFIED"} if readable else None) for v in ends}
    return ar


def test_summary_compares_the_pairs_and_checks_the_killed_station() -> None:
    pairs = [_run("flight 1", "SATISFIED"), _run("agents flight 1", "SATISFIED"),
             _run("flight 2", "VIOLATED"), _run("agents flight 2", "VIOLATED")]
    kill = _run("station killed (land)", "TRUNCATED", policies=["land"], policy="land")
    s = A.summary("px4", [*pairs, kill])
    assert s["same_verdicts"] and s["kill_ok"] and s["all_end_states_safe"]
    assert s["policies"] == ["land"]
    assert s["satisfied_with"] == s["satisfied_without"] == "1/2"
    differ = [pairs[0], _run("agents flight 1", "VIOLATED")]
    assert not A.summary("px4", differ)["same_verdicts"]
    # the kill fails on a vehicle left armed, a policy not applied, an unreadable agent log
    for bad in (_run("station killed (land)", "TRUNCATED", safe=False, policies=["land"],
                     policy="land"),
                _run("station killed (land)", "TRUNCATED", policies=[], policy="land"),
                _run("station killed (land)", "TRUNCATED", policies=["finish"], policy="land"),
                _run("station killed (land)", "TRUNCATED", policies=["land"], policy="land",
                     readable=False)):
        assert A.summary("px4", [*pairs, bad])["kill_ok"] is False
    assert A.summary("px4", pairs)["kill_ok"] is None  # not run
