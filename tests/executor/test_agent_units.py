"""Onboard agents without flying: the plan/1 fields, heartbeats and acks, the separation
prediction, the mission's ground-link policy, and an agent that takes plans only from the
ground station of its session, for its mission."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from fly_support import mission_on_ports, out_and_back_plan, taskless
from ports import free_port

from executor.agent import protocol as proto
from executor.agent.agent import Agent, merge
from executor.agent.separation import Neighbour, hold_trajectory, predict, rejoin_trajectory
from executor.bus.messages import (
    PLAN_ACK,
    BusMessageError,
    GroundHeartbeat,
    PlanAck,
    TrajectoryMessage,
)
from planning.mission import MissionError, mission_from_dict, mission_to_dict
from planning.trajectory import VehicleTrajectory


def _hover(vid: str, p, n: int = 41, ts: float = 0.05) -> VehicleTrajectory:
    t = np.arange(n) * ts
    return VehicleTrajectory(vid, t, np.repeat(np.asarray(p, float)[None], n, 0),
                             np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n))


def test_plan_message_carries_splice_and_digest_and_old_ones_still_read() -> None:
    msg = TrajectoryMessage.from_trajectory(_hover("d1", (0, 0, 1)), 3, "replan")
    msg.splice_from, msg.mission_digest = 1.25, "abc"
    back = TrajectoryMessage.from_json(msg.to_json())
    assert back.splice_from == 1.25 and back.mission_digest == "abc"
    data = msg.to_dict()
    del data["splice_from"], data["mission_digest"]
    old = TrajectoryMessage.from_dict(data)  # a plan/1 from before these fields
    assert old.splice_from is None and old.mission_digest is None


def test_heartbeat_and_ack_are_validated_naming_the_field() -> None:
    hb = GroundHeartbeat.from_dict({"sent_wall": 10.0, "speedup": 2, "mission_start_wall": None,
                                    "plan_versions": {"d1": 2}, "boot": "x"})
    assert hb.speedup == 2.0 and hb.mission_start_wall is None and hb.land is False
    assert GroundHeartbeat.from_dict(GroundHeartbeat(1.0, land=True).to_dict()).land is True
    with pytest.raises(BusMessageError, match="speedup"):
        GroundHeartbeat.from_dict({"sent_wall": 1.0, "speedup": 0})
    with pytest.raises(BusMessageError, match="'sent_wall'"):
        GroundHeartbeat.from_dict({"speedup": 1.0})
    ack = PlanAck.from_dict(PlanAck(4, False, "late", None).to_dict())
    assert (ack.plan_version, ack.accepted, ack.reason) == (4, False, "late")
    with pytest.raises(BusMessageError, match="'accepted'"):
        PlanAck.from_dict({"plan_version": 1, "accepted": "yes"})


def test_prediction_holds_for_an_approaching_neighbour_not_for_one_the_plan_leaves() -> None:
    ts = 0.05
    own = _hover("a", (0.0, 0.0, 1.0))
    # a neighbour 2 m east closing at 1.5 m/s: 0.5 m after 1 s (constant velocity)
    nb = Neighbour("b", 0.0, np.array([2.0, 0.0, 1.0]), np.array([-1.5, 0.0, 0.0]))
    th = predict(np.array([0.0, 0.0, 1.0]), own, 0.0, nb, 1.0, ts)
    assert th.distance == pytest.approx(0.5, abs=1e-9) and th.after == pytest.approx(1.0)
    assert th.now == pytest.approx(2.0)
    # the same neighbour, but the plan moves this vehicle west at 1.5 m/s: resolved
    t = np.arange(41) * ts
    away = VehicleTrajectory("a", t, np.column_stack([-1.5 * t, 0 * t, 1 + 0 * t]),
                             np.tile([-1.5, 0, 0], (41, 1)), np.zeros((41, 3)), np.zeros(41))
    th = predict(np.array([0.0, 0.0, 1.0]), away, 0.0, nb, 1.0, ts)
    assert th.distance == pytest.approx(2.0, abs=1e-9)
    # an old status is extrapolated by its age
    stale = Neighbour("b", -0.5, np.array([2.75, 0.0, 1.0]), np.array([-1.5, 0.0, 0.0]))
    assert predict(np.array([0.0, 0.0, 1.0]), own, 0.0, stale, 1.0, ts).distance == \
        pytest.approx(0.5, abs=1e-9)


def test_hold_brakes_to_rest_and_rejoin_ends_on_the_plan() -> None:
    ts = 0.05
    t = np.arange(201) * ts
    plan = VehicleTrajectory("a", t, np.column_stack([0.5 * t, 0 * t, 1 + 0 * t]),
                             np.tile([0.5, 0, 0], (201, 1)), np.zeros((201, 3)), np.zeros(201))
    hold = hold_trajectory("a", plan, 2.0, 1.0, ts)
    assert hold.t[0] == pytest.approx(2.0)
    assert np.allclose(hold.v[-1], 0) and hold.p[-1, 0] == pytest.approx(1.0 + 0.125)
    back = rejoin_trajectory("a", hold.p[-1], 0.0, plan, 4.0, 1.0, 1.0, ts)
    assert np.allclose(np.diff(back.t), ts)  # one grid
    steps = np.linalg.norm(np.diff(back.p, axis=0), axis=1)
    assert steps.max() <= 1.0 * ts + 1e-3  # no jump where the line meets the plan
    tail = back.t >= 8.0
    assert np.allclose(back.p[tail, 0], 0.5 * back.t[tail], atol=1e-3)  # on the plan again
    assert np.allclose(back.p[-1], plan.p[-1])  # and flies it to its end
    merged = merge(plan, hold, 2.0)
    assert merged.t[0] == 0.0 and np.allclose(merged.p[-1], hold.p[-1])


def test_ground_link_policy_is_a_mission_field_with_a_default() -> None:
    m = taskless(mission_on_ports(20000))
    assert m.safety.on_ground_link_loss == "finish" and m.safety.ground_link_timeout == 2.0
    data = mission_to_dict(m)
    data["safety"]["on_ground_link_loss"] = "land"
    assert mission_from_dict(data).safety.on_ground_link_loss == "land"
    data["safety"]["on_ground_link_loss"] = "rtl"
    with pytest.raises((MissionError, ValueError), match="on_ground_link_loss"):
        mission_from_dict(data)


def test_mission_digest_ignores_the_links_not_the_mission() -> None:
    a = taskless(mission_on_ports(20000))
    b = taskless(mission_on_ports(21000))  # other URLs
    assert proto.mission_digest(a) == proto.mission_digest(b)
    c = a.model_copy(update={"safety": a.safety.model_copy(update={"separation": 2.0})})
    assert proto.mission_digest(c) != proto.mission_digest(a)


def test_agent_takes_its_plan_only_from_its_session_and_for_its_mission() -> None:
    """On a loopback bus: a plan from another session is never seen; one for another mission
    file is refused with a plan_ack saying why; the ground station's own is acknowledged."""
    from executor.bus.bus import Bus
    from executor.bus.messages import BusEvent

    plan = out_and_back_plan(taskless(mission_on_ports(20000)))
    mission = plan.mission
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    buses = []
    try:
        ground = Bus.open(mission.name, rendezvous=endpoint, session_id="s1", station="gs")
        buses.append(ground)
        intruder = Bus.open(mission.name, rendezvous=endpoint, session_id="s2", station="gs")
        buses.append(intruder)
        mine = Bus.open(mission.name, rendezvous=endpoint, session_id="s1",
                        station=proto.agent_station("uav1"))
        buses.append(mine)
        agent = Agent(mission, "uav1", "udpin://127.0.0.1:1", mine, ground_station="gs")
        agent.subscribe()
        acks: list[PlanAck] = []
        got = threading.Event()

        def on_event(ev: BusEvent) -> None:
            if ev.kind == PLAN_ACK:
                acks.append(PlanAck.from_dict(ev.data))
                got.set()

        ground.subscribe_events(on_event, vehicle="uav1", session="s1")
        assert ground.wait_for_subscribers(["uav1"], "plan", timeout=10.0)
        assert mine.wait_for_subscribers(["uav1"], "events", timeout=10.0)

        def send(bus: Bus, version: int, digest: str) -> None:
            msg = TrajectoryMessage.from_trajectory(plan.trajectories["uav1"], version, "initial")
            msg.mission_digest = digest
            bus.publish_plan(msg)

        send(intruder, 7, proto.mission_digest(mission))
        send(ground, 1, "0000000000000000")
        assert got.wait(10.0)
        assert acks[0].plan_version == 1 and not acks[0].accepted
        assert "another mission" in acks[0].reason
        got.clear()
        send(ground, 2, proto.mission_digest(mission))
        assert got.wait(10.0)
        assert acks[-1].plan_version == 2 and acks[-1].accepted
        assert agent.wait_for_plan() and agent.plan_version == 2
        time.sleep(0.2)
        assert all(a.plan_version != 7 for a in acks)  # the other session's: never taken
        assert mine.drop_counts().get("session", 0) >= 1
        # the agent-mode ground station's splice: sent, acknowledged, a refusal raised as
        # Flight.splice raises it (here: the agent's mission clock has not started)
        from executor.agent.ground import GroundOptions, GroundStation

        gs = GroundStation(plan, ground, options=GroundOptions(ack_timeout=10.0))
        ground.subscribe_events(gs._on_event, session="s1")
        time.sleep(0.2)
        with pytest.raises(ValueError, match="mission clock has not started"):
            gs.splice("uav1", plan.trajectories["uav1"], 1.0)
        assert gs.versions["uav1"] == 2 and gs.acks[("uav1", 2)].accepted is False
    finally:
        for b in buses:
            b.close()
