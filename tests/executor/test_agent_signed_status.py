"""Session-key signatures of what the agents send (:mod:`executor.agent.auth`): their statuses
and their events (the plan acks among them). The signed status survives the wire, a change to
any field of it (the sample's wall time too) is refused; then on a loopback bus, the ground
station and a neighbouring agent take only what the agent signed, and refuse and count an
intruder's statuses and acks under the agent's own station id."""

from __future__ import annotations

import copy
import socket
import time
from pathlib import Path

import pytest
from fly_support import mission_on_ports, out_and_back_plan, taskless
from ports import free_port

from executor.agent import protocol as proto
from executor.agent.agent import Agent
from executor.agent.auth import (
    AGENT_EVENT,
    STATUS,
    Refusals,
    SessionKey,
    Signer,
    Verifier,
    event_fields,
    status_fields,
    status_stream,
)
from executor.bus.messages import PLAN_ACK, BusEvent, PlanAck, VehicleStatus
from vehicles.signing import write_key


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "session.key"
    write_key(path)
    return path


@pytest.fixture(scope="module")
def plan():
    return out_and_back_plan(taskless(mission_on_ports(20000)))


def _status(vid: str = "uav1", x: float = 1.0) -> VehicleStatus:
    return VehicleStatus(vehicle=vid, t_mission=2.5, position=(x, 2.0, 3.0),
                         velocity=(0.1, 0.0, -0.2), mode="OFFBOARD", armed=True, yaw=0.3,
                         plan_version=2, landed="IN_AIR", wall_time=1.8e9 + 0.123456,
                         mission="m", station=proto.agent_station(vid), session="s1")


def test_signed_status_survives_the_wire_and_any_change_is_refused(key_file: Path) -> None:
    key = SessionKey.from_file(key_file, "s1")
    now = 1.8e9 + 1.0
    signer, verifier = Signer(key, clock=lambda: now), Verifier(key, clock=lambda: now)
    st = _status()
    st.signature = signer.sign(STATUS, status_fields(st))
    back = VehicleStatus.from_json(st.to_json())
    assert back.signature == st.signature
    assert verifier.check(status_stream("uav1"), STATUS, status_fields(back),
                          back.signature) is None
    # the bus's sequence number is not signed; the position, the sample's wall time, the
    # armed flag, the plan version and the station id are
    for change in (lambda s: setattr(s, "position", (1.01, 2.0, 3.0)),
                   lambda s: setattr(s, "wall_time", s.wall_time + 0.5),
                   lambda s: setattr(s, "armed", False),
                   lambda s: setattr(s, "plan_version", 3),
                   lambda s: setattr(s, "station", "agent-uav2")):
        fresh = _status()
        fresh.signature = signer.sign(STATUS, status_fields(fresh))
        tampered = copy.deepcopy(fresh)
        change(tampered)
        reason = verifier.check(status_stream("uav1"), STATUS, status_fields(tampered),
                                tampered.signature)
        assert reason is not None and reason.startswith("bad_tag"), reason
    resent = copy.deepcopy(st)
    resent.seq = 99
    reason = verifier.check(status_stream("uav1"), STATUS, status_fields(resent),
                            resent.signature)
    assert reason is not None and reason.startswith("replay")  # the tag passes, the counter not
    # an event's signature is not a status's (the kind is signed)
    ev = BusEvent(vehicle="uav1", kind=PLAN_ACK, data={"plan_version": 1}, mission="m",
                  station="agent-uav1", session="s1")
    sig = signer.sign(AGENT_EVENT, event_fields(ev))
    assert verifier.check("x", STATUS, event_fields(ev), sig).startswith("bad_tag")
    assert verifier.check("x", AGENT_EVENT, event_fields(ev), sig) is None
    # no signature at all
    assert verifier.check(status_stream("uav1"), STATUS, status_fields(_status()),
                          None).startswith("unsigned")


def test_an_unsigned_status_is_unchanged_on_the_wire() -> None:
    """Without a session key nothing is added: the status's JSON has no signature field."""
    assert "signature" not in _status().to_dict()


def test_refusals_are_counted_always_and_reported_at_most_every_period(key_file: Path) -> None:
    key = SessionKey.from_file(key_file, "s1")
    now = [0.0]
    said: list[tuple[str, str]] = []
    r = Refusals(key, lambda kind, why, detail, counts: said.append((kind, why)), every=5.0,
                 clock=lambda: now[0])
    fields = status_fields(_status())
    for _ in range(3):
        assert not r.passes("status/uav1", STATUS, fields, None)
    now[0] = 6.0
    assert not r.passes("status/uav1", STATUS, fields, "junk")
    assert not r.passes("status/uav1", STATUS, fields, None)
    assert said == [(STATUS, "unsigned"), (STATUS, "malformed"), (STATUS, "unsigned")]
    assert r.verifier.summary()["unsigned"] == 4 and r.verifier.summary()["malformed"] == 1
    assert r.passes("status/uav1", STATUS, fields, Signer(key).sign(STATUS, fields))


def _wait(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_station_and_neighbour_take_only_what_the_agent_signed(key_file: Path, plan) -> None:
    """A loopback bus: uav1's agent signs its statuses and acks; an intruder publishing under
    uav1's agent station id (unsigned, altered, replayed, another key) is refused by the
    ground station and by uav2's agent, counted and said (``auth_refused``)."""
    from executor.agent.ground import GroundStation
    from executor.bus.bus import Bus

    mission = plan.mission
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    buses: list[Bus] = []
    try:
        def bus(station: str) -> Bus:
            b = Bus.open(mission.name, rendezvous=endpoint, session_id="s1", station=station)
            buses.append(b)
            return b

        ground = bus("gs")
        one = bus(proto.agent_station("uav1"))
        intruder = bus(proto.agent_station("uav1"))
        two = bus(proto.agent_station("uav2"))
        key = SessionKey.from_file(key_file, "s1")
        agent1 = Agent(mission, "uav1", "udpin://127.0.0.1:1", one, session_key=key)
        agent2 = Agent(mission, "uav2", "udpin://127.0.0.1:1", two, session_key=key)
        agent2.options.auth_report_every = 0.0
        agent2.subscribe()
        gs = GroundStation(plan, ground, session_key=key)
        gs.refusals._every = 0.0  # every refusal said
        ground.subscribe_status(gs._on_status, session="s1")
        ground.subscribe_events(gs._on_event, session="s1")
        for b in (one, intruder):
            assert b.wait_for_subscribers(["uav1"], "status", timeout=10.0)
            assert b.wait_for_subscribers(["uav1"], "events", timeout=10.0)

        def status(x: float) -> VehicleStatus:
            st = _status("uav1", x)
            st.mission, st.wall_time = mission.name, time.time()
            return st

        genuine = agent1._signed(status(1.0))
        one.publish_status(genuine)
        assert _wait(lambda: "uav1" in gs.statuses and "uav1" in agent2.guard.neighbours)
        assert gs.statuses["uav1"].position[0] == pytest.approx(1.0)
        agent1._ack(1, True)  # a signed plan ack
        assert _wait(lambda: gs.acked.get("uav1") == 1)
        # the intruder: unsigned, a signed status altered, the genuine one again, another key
        intruder.publish_status(status(9.0))
        altered = copy.deepcopy(genuine)
        altered.position = (9.0, 2.0, 3.0)
        intruder.publish_status(altered)
        intruder.publish_status(copy.deepcopy(genuine))
        other = key_file.with_name("other.key")
        write_key(other)
        wrong = status(9.0)
        wrong.station, wrong.session = proto.agent_station("uav1"), "s1"
        wrong.signature = Signer(SessionKey.from_file(other, "s1")).sign(STATUS,
                                                                         status_fields(wrong))
        intruder.publish_status(wrong)
        forged_ack = BusEvent(vehicle="uav1", kind=PLAN_ACK, message="uav1: plan 5 accepted",
                              data=PlanAck(plan_version=5, accepted=True).to_dict())
        intruder.publish_event(forged_ack)
        want = {"unsigned": 2, "bad_tag": 1, "replay": 1, "wrong_key": 1}
        assert _wait(lambda: all(gs.refusals.verifier.summary()[k] >= n
                                 for k, n in want.items())), gs.refusals.verifier.summary()
        assert _wait(lambda: all(agent2.verifier.summary()[k] >= n for k, n in
                                 {"unsigned": 1, "bad_tag": 1, "replay": 1,
                                  "wrong_key": 1}.items())), agent2.verifier.summary()
        assert gs.statuses["uav1"].position[0] == pytest.approx(1.0)  # nothing forged taken
        assert agent2.guard.neighbours["uav1"].position[0] == pytest.approx(1.0)
        assert gs.acked["uav1"] == 1 and ("uav1", 5) not in gs.acks
        said = [e for e in gs.events if e.kind == "auth_refused"]
        assert {e.fields["reason"] for e in said} >= set(want), [e.fields for e in said]
        assert any(e.fields["what"] == AGENT_EVENT for e in said)
        # the agent's next status still passes (its counter is above the replayed one)
        one.publish_status(agent1._signed(status(1.5)))
        assert _wait(lambda: gs.statuses["uav1"].position[0] == pytest.approx(1.5))
    finally:
        for b in buses:
            b.close()
