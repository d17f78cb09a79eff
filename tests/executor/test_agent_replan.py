"""A replan in agent mode: ``executor dry-run --agents`` with one vehicle pushed off its plan by
a mock fault; the ground station's monitor replans it, the splice goes to its agent, which
acknowledges and flies it.

The push is on the mock's arming clock, while the mission clock of an agent-mode flight starts
when every agent is at its first sample and the station is ready. The station sends the plans
only once its start conditions (the replanner's solvers) hold, so the time from arming to
mission time 0 is the vehicles' own (takeoff, transit to the first sample, the slowest agent,
the start lead): ~7 s at any load. The push is placed in the middle of a window of the plan
where any push triggers a replan that has time to rejoin, wide enough for seconds of error in
that offset; after the flight the push's actual mission time is read from the agent's log (the one
instantaneous jump in its own telemetry; ``at`` + the ``armed`` event's mission time is only
a guess when a loaded mock slips behind its speed-up) and must lie in the window — the test
fails (saying so) if it did not, instead of passing on a flight that was never disturbed.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from fly_support import mission_on_ports, out_and_back_plan, taskless
from ports import free_block

from executor.log.flightlog import read_flight_log
from planning.plan_io import write_plan

SPEEDUP = 2.0
HORIZON = 16.0  # s: out 2-5 s, back 7-10 s, hover to the end
#: measured 7.0-7.3 s (plans sent after the solvers, K = 2, load 1-8)
ARMING_TO_MISSION_AGENTS = 7.0
T_PUSH = 6.0  # planned mission time of the push
#: mission times a push may land in and still be replanned, rejoined and landed in time: after
#: the clock started (a push before it is corrected by the agent's own transit), and the
#: rejoin (1.5 m at 60 % of 1 m/s: ~3 s) done before the end and the home hold
WINDOW = (1.0, HORIZON - 6.0)
PUSH_ENU = (-1.5, 0.0, 0.0)  # west: away from uav2, inside the workspace (x ≥ -4 m)
VID = "uav1"


def _plan():
    m = taskless(mission_on_ports(20000))
    m = m.model_copy(update={"timing": m.timing.model_copy(update={"horizon": HORIZON})})
    return out_and_back_plan(m)


@pytest.mark.slow
def test_a_pushed_vehicle_is_replanned_and_its_agent_flies_the_splice(tmp_path: Path,
                                                                       capsys) -> None:
    """uav1 pushed 1.5 m west mid-mission: the station's ``replan`` event rejoins it, the
    agent acknowledges plan 2 and streams it (its setpoints leave the first plan from the
    splice on), the mission ends, every mock says it is disarmed on the ground, the verdict is
    SATISFIED (unless the loaded machine made the mocks slip: then the output says so)."""
    from executor.cli.main import main

    plan = _plan()
    path = write_plan(plan, tmp_path / "plan.mcap")
    at = ARMING_TO_MISSION_AGENTS + T_PUSH
    faults = tmp_path / "push.yaml"
    faults.write_text("clock: arming\nevents:\n"
                      f"  - {{at: {at:.2f}, kind: push, enu: {list(PUSH_ENU)}}}\n")
    log = tmp_path / "flight.mcap"
    code = main(["dry-run", str(path), "--agents", "--speedup", f"{SPEEDUP:g}", "--no-tui",
                 "--log", str(log), "--base-port", str(free_block(43)),
                 "--faults", f"{VID}={faults}", "--mock-arg=--realism-off=wander"])
    out = " ".join(capsys.readouterr().out.split())
    tail = out[-4000:]

    # the push happened inside the window: its mission time from the agent's own telemetry
    # (an instantaneous 1.5 m jump; a mock that slipped behind its speed-up under load makes
    # the arming clock lag the mission clock, so ``at`` minus the arming offset only guesses it)
    agent = read_flight_log(tmp_path / f"flight-agent-{VID}.mcap")
    armed = agent.events_of("armed")
    assert armed and agent.events_of("mission_start"), tail
    v = agent.vehicles[VID]
    steps = np.linalg.norm(np.diff(v.position, axis=0), axis=1)
    jumps = np.flatnonzero(steps > 1.0)
    assert len(jumps) == 1, (v.t[jumps], steps[jumps], tail)
    assert steps[jumps[0]] == pytest.approx(np.linalg.norm(PUSH_ENU), abs=0.3)
    t_push = float(v.t[jumps[0] + 1])
    assert WINDOW[0] <= t_push <= WINDOW[1], (
        f"the push came at mission time {t_push:.2f} s, outside {WINDOW}: arming is now "
        f"{-armed[0].t:.2f} s before mission time 0 (update ARMING_TO_MISSION_AGENTS)")

    # the station replanned the pushed vehicle, after the push, and rejoined its plan
    ground = read_flight_log(log)
    replans = [e for e in ground.events_of("replan") if e.vehicle == VID]
    assert replans, f"no replan of {VID} (push at t={t_push:.2f} s)\n{tail}"
    first = replans[0]
    assert first.fields["result"] == "rejoined", [e.fields for e in replans]
    assert t_push - 0.1 <= first.fields["t_trigger"] <= t_push + 1.0, (t_push, first.fields)
    assert first.fields["deviation"] > plan.mission.safety.replan_threshold
    version = first.fields["plan_version"]
    assert version >= 2
    assert not [e for e in ground.events_of("replan") if e.vehicle != VID], \
        "only the pushed vehicle is replanned"
    # ... the agent acknowledged that version (logged by the station) ...
    acks = [e for e in ground.events_of("plan_acked")
            if e.vehicle == VID and e.fields.get("plan_version") == version]
    assert acks, [e.fields for e in ground.events_of("plan_acked")]
    from_k = acks[0].fields["from_k"]
    assert from_k is not None and from_k * plan.mission.ts == pytest.approx(
        first.fields["splice_time"], abs=1e-6)

    # ... and flew it: its own log says so, and its setpoints follow plan 2 from the splice on
    spliced = [e for e in agent.events_of("agent_splice") if e.fields["plan_version"] == version]
    assert spliced and spliced[0].fields["from_k"] == from_k, [e.kind for e in agent.events]
    ref = plan.trajectories[VID]
    t_splice = from_k * plan.mission.ts
    planned = np.column_stack([np.interp(v.setpoint_t, ref.t, ref.p[:, j]) for j in range(3)])
    off_plan = np.linalg.norm(v.setpoint_p - planned, axis=1)
    mission = (v.setpoint_t >= 0.0) & (v.setpoint_t <= HORIZON)
    before = mission & (v.setpoint_t < t_splice - 1e-6)
    after = mission & (v.setpoint_t >= t_splice - 1e-6)
    assert before.any() and after.any()
    # plan 1 as sent up to the splice (the push changes nothing the agent streams) ...
    assert off_plan[before].max() < 1e-3
    # ... then plan 2: the rejoin from where the vehicle was pushed to, not plan 1
    assert off_plan[np.flatnonzero(after)[0]] > 0.1, off_plan[after][:5]
    # it is back on its plan at the end, by its own telemetry
    end = (v.t > HORIZON - 1.5) & (v.t <= HORIZON)
    pos = np.column_stack([np.interp(v.t[end], ref.t, ref.p[:, j]) for j in range(3)])
    assert np.linalg.norm(v.position[end] - pos, axis=1).max() < \
        plan.mission.safety.replan_threshold

    # every vehicle down, disarmed, by the mocks' own telemetry; every agent's log readable
    states = re.findall(r"mock end state: (\w+): (disarmed, on ground)?", out)
    assert sorted(vid for vid, _ in states) == sorted(plan.mission.vehicle_ids), tail
    assert all(ok for _, ok in states) and "not disarmed" not in out, tail
    for vid in plan.mission.vehicle_ids:
        other = read_flight_log(tmp_path / f"flight-agent-{vid}.mcap")
        assert other.events_of("mission_end") and not other.truncated, vid
    # signed: the dry run's fresh session key; every agent took only signed messages
    bus = ground.events_of("bus")
    assert bus and bus[0].fields["session_key"], [e.fields for e in bus]
    for vid in plan.mission.vehicle_ids:
        auth = read_flight_log(tmp_path / f"flight-agent-{vid}.mcap").events_of("auth_summary")
        assert auth and auth[-1].fields["accepted"] > 0, vid
        assert auth[-1].fields["unsigned"] == auth[-1].fields["bad_tag"] == 0, auth[-1].fields
    # the verdict (not a measurement when the simulation slipped)
    slipped = "the simulation slipped" in out
    assert code == (1 if slipped else 0), tail
    if not slipped:
        assert "verdict: SATISFIED" in out, tail
