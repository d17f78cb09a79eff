"""Session-key signatures of the ground station's plans, splices and heartbeats
(:mod:`executor.agent.auth`): accepted, tampered, wrong key, replayed, stale, unsigned, and an
agent without a key; then on a loopback bus, a real agent taking only what its station signed."""

from __future__ import annotations

import copy
import socket
import threading
import time
from pathlib import Path

import pytest
from fly_support import mission_on_ports, out_and_back_plan, taskless
from ports import free_port

from executor.agent import protocol as proto
from executor.agent.agent import Agent
from executor.agent.auth import (
    HEARTBEAT,
    PLAN,
    SIGNATURE_VERSION,
    SessionKey,
    SessionKeyError,
    Signer,
    Verifier,
    canonical,
    event_fields,
)
from executor.bus.messages import PLAN_ACK, BusEvent, PlanAck, TrajectoryMessage
from vehicles.signing import write_key


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "session.key"
    write_key(path)
    return path


@pytest.fixture(scope="module")
def plan():
    return out_and_back_plan(taskless(mission_on_ports(20000)))


def _plan_fields(plan, version: int = 1, splice_from: float | None = None) -> dict:
    msg = TrajectoryMessage.from_trajectory(plan.trajectories["uav1"], version, "initial")
    msg.splice_from = splice_from
    msg.mission_digest = proto.mission_digest(plan.mission)
    msg.mission, msg.station, msg.session = plan.mission.name, "gs", "s1"
    return msg.to_dict()


def test_signed_plan_is_accepted_and_any_change_is_refused(key_file: Path, plan) -> None:
    key = SessionKey.from_file(key_file, "s1")
    signer, verifier = Signer(key), Verifier(key)
    fields = _plan_fields(plan, 2, splice_from=3.5)
    sig = signer.sign(PLAN, fields)
    assert sig.startswith(SIGNATURE_VERSION + ";" + key.key_id + ";")
    # the bus's own stamps are not signed: a different seq / wall time still verifies
    stamped = dict(fields, seq=41, wall_time=1.0e9, signature=sig)
    assert verifier.check("plan/uav1", PLAN, stamped, sig) is None
    # every signed field counts: a sample, the splice time, the version, the session id
    for change in (lambda f: f["p"][10].__setitem__(0, f["p"][10][0] + 0.01),
                   lambda f: f.__setitem__("splice_from", 1.0),
                   lambda f: f.__setitem__("plan_version", 3),
                   lambda f: f.__setitem__("session", "s2"),
                   lambda f: f.__setitem__("vehicle", "uav2")):
        fresh = _plan_fields(plan, 2, splice_from=3.5)
        sig = signer.sign(PLAN, fresh)
        tampered = copy.deepcopy(fresh)
        change(tampered)
        reason = verifier.check("plan/uav1", PLAN, tampered, sig)
        assert reason is not None and reason.startswith("bad_tag"), reason
    # a heartbeat's signature does not pass for a plan (the kind is signed)
    sig = signer.sign(HEARTBEAT, fields)
    assert verifier.check("plan/uav1", PLAN, fields, sig).startswith("bad_tag")
    assert verifier.refused["bad_tag"] == 6 and verifier.accepted == 1


def test_wrong_key_another_session_and_a_bad_key_file(key_file: Path, tmp_path: Path,
                                                      plan) -> None:
    other = tmp_path / "other.key"
    write_key(other)
    mine = Verifier(SessionKey.from_file(key_file, "s1"))
    fields = _plan_fields(plan)
    reason = mine.check("plan/uav1", PLAN, fields,
                        Signer(SessionKey.from_file(other, "s1")).sign(PLAN, fields))
    assert reason.startswith("wrong_key") and "another --session-key" in reason
    # the same file for another session is another key
    reason = mine.check("plan/uav1", PLAN, fields,
                        Signer(SessionKey.from_file(key_file, "s2")).sign(PLAN, fields))
    assert reason.startswith("wrong_key")
    assert mine.refused["wrong_key"] == 2 and mine.accepted == 0
    bad = tmp_path / "bad.key"
    bad.write_text("not hex\n")
    with pytest.raises(SessionKeyError, match="bad.key"):
        SessionKey.from_file(bad, "s1")


def test_replayed_and_stale_messages_are_refused(key_file: Path, plan) -> None:
    key = SessionKey.from_file(key_file, "s1")
    now = [1_800_000_000.0]
    signer, verifier = Signer(key, clock=lambda: now[0]), Verifier(key, clock=lambda: now[0])
    fields = _plan_fields(plan)
    first = signer.sign(PLAN, fields)
    second = signer.sign(PLAN, fields)  # the same instant: the counter still increases
    assert verifier.check("plan/uav1", PLAN, fields, first) is None
    assert verifier.check("plan/uav1", PLAN, fields, first).startswith("replay")
    assert verifier.check("plan/uav1", PLAN, fields, second) is None
    # one replay window per stream: a heartbeat signed before the plan is not a replay
    hb = BusEvent(vehicle=proto.FLEET_KEY, kind="ground_heartbeat", data={"sent_wall": 1.0},
                  mission=plan.mission.name, station="gs", session="s1")
    early = signer.sign(HEARTBEAT, event_fields(hb))
    assert verifier.check(HEARTBEAT, HEARTBEAT, event_fields(hb), early) is None
    assert verifier.check(HEARTBEAT, HEARTBEAT, event_fields(hb), early).startswith("replay")
    # a recording played back later (to an agent started again: no counter yet)
    recorded = signer.sign(PLAN, fields)
    now[0] += 31.0
    late = Verifier(key, clock=lambda: now[0])
    assert late.check("plan/uav1", PLAN, fields, recorded).startswith("stale")
    # a station started again counts on from its clock, above its predecessor
    assert late.check("plan/uav1", PLAN, fields,
                      Signer(key, clock=lambda: now[0]).sign(PLAN, fields)) is None
    assert verifier.refused["replay"] == 2 and late.refused["stale"] == 1


def test_unsigned_and_malformed_are_refused_and_no_key_takes_everything(key_file: Path,
                                                                        plan) -> None:
    key = SessionKey.from_file(key_file, "s1")
    verifier = Verifier(key)
    fields = _plan_fields(plan)
    assert verifier.check("plan/uav1", PLAN, fields, None).startswith("unsigned")
    for sig in ("x", f"{SIGNATURE_VERSION};{key.key_id};12;abc",
                f"stlfleet.agent-hmac/9;{key.key_id};12;{'0' * 64}",
                f"{SIGNATURE_VERSION};{key.key_id};-1;{'0' * 64}",
                f"{SIGNATURE_VERSION};{key.key_id};1\u00b2;{'0' * 64}",  # a Unicode digit
                f"{SIGNATURE_VERSION};{key.key_id};12;" + "\u00e9" * 64,  # not ASCII
                f"{SIGNATURE_VERSION};{key.key_id};12;{'0' * 64};x"):
        assert verifier.check("plan/uav1", PLAN, fields, sig).startswith("malformed"), sig
    assert verifier.summary()["unsigned"] == 1 and verifier.summary()["malformed"] == 7
    # without a key: as on a bus without session keys, signed or not, counted as unchecked
    none = Verifier(None)
    assert none.check("plan/uav1", PLAN, fields, None) is None
    assert none.check("plan/uav1", PLAN, fields, Signer(key).sign(PLAN, fields)) is None
    assert none.summary()["unchecked"] == 2 and sum(none.refused.values()) == 0


def test_canonical_form_survives_the_wire(key_file: Path, plan) -> None:
    """What the station signs is what the agent recomputes from the decoded message."""
    fields = _plan_fields(plan, 4, splice_from=2.25)
    back = TrajectoryMessage.from_json(TrajectoryMessage.from_dict(fields).to_json())
    assert canonical(PLAN, back.to_dict()) == canonical(PLAN, fields)


def test_agent_on_the_bus_flies_only_what_its_station_signed(key_file: Path, tmp_path: Path,
                                                             plan) -> None:
    """A loopback bus: the signing station's plan and heartbeats are taken; an intruder with
    the same session and station ids is refused — unsigned, a signed plan altered, a signed
    plan replayed, a plan signed with another key — counted, and said on the bus
    (``auth_refused``); the station's later splice still passes."""
    from executor.agent.ground import GroundStation
    from executor.bus.bus import Bus

    mission = plan.mission
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    buses: list[Bus] = []
    try:
        ground = Bus.open(mission.name, rendezvous=endpoint, session_id="s1", station="gs")
        buses.append(ground)
        intruder = Bus.open(mission.name, rendezvous=endpoint, session_id="s1", station="gs")
        buses.append(intruder)
        mine = Bus.open(mission.name, rendezvous=endpoint, session_id="s1",
                        station=proto.agent_station("uav1"))
        buses.append(mine)
        agent = Agent(mission, "uav1", "udpin://127.0.0.1:1", mine, ground_station="gs",
                      session_key=SessionKey.from_file(key_file, "s1"))
        agent.options.auth_report_every = 0.0  # every refusal said on the bus
        agent.subscribe()
        gs = GroundStation(plan, ground, session_key=SessionKey.from_file(key_file, "s1"))
        acks: list[PlanAck] = []
        refusals: list[BusEvent] = []
        cv = threading.Condition()

        def on_event(ev: BusEvent) -> None:
            with cv:
                if ev.kind == PLAN_ACK:
                    acks.append(PlanAck.from_dict(ev.data))
                elif ev.kind == "auth_refused":
                    refusals.append(ev)
                cv.notify_all()

        def wait(cond, timeout: float = 10.0) -> bool:
            with cv:
                return cv.wait_for(cond, timeout)

        ground.subscribe_events(on_event, vehicle="uav1", session="s1")
        assert ground.wait_for_subscribers(["uav1"], "plan", timeout=10.0)
        assert mine.wait_for_subscribers(["uav1"], "events", timeout=10.0)
        captured: list[TrajectoryMessage] = []

        def on_plan(msg: TrajectoryMessage) -> None:
            with cv:
                captured.append(msg)
                cv.notify_all()

        intruder.subscribe_plans(on_plan, vehicle="uav1", session="s1")

        def forged(version: int) -> TrajectoryMessage:
            msg = TrajectoryMessage.from_trajectory(plan.trajectories["uav1"], version, "x")
            msg.mission_digest = proto.mission_digest(mission)
            return msg

        intruder.publish_plan(forged(7))  # unsigned
        assert wait(lambda: len(refusals) >= 1)
        assert refusals[0].data["reason"] == "unsigned" and not acks
        gs._send("uav1", plan.trajectories["uav1"], 1, "initial")  # signed
        assert wait(lambda: len(acks) >= 1)
        assert acks[0].plan_version == 1 and acks[0].accepted
        assert agent.wait_for_plan() and agent.plan_version == 1
        assert wait(lambda: any(m.plan_version == 1 for m in captured))
        genuine = next(m for m in captured if m.plan_version == 1)
        assert genuine.signature and genuine.signature.startswith(SIGNATURE_VERSION)
        replay = copy.deepcopy(genuine)
        intruder.publish_plan(replay)  # the station's own, again
        altered = copy.deepcopy(genuine)
        altered.plan_version, altered.signature = 8, genuine.signature
        intruder.publish_plan(altered)
        other = tmp_path / "other.key"
        write_key(other)
        wrong = forged(9)
        wrong.mission, wrong.station, wrong.session = mission.name, "gs", "s1"
        wrong.signature = Signer(SessionKey.from_file(other, "s1")).sign(PLAN, wrong.to_dict())
        intruder.publish_plan(wrong)
        assert wait(lambda: len(refusals) >= 4), [e.data for e in refusals]
        assert [e.data["reason"] for e in refusals] == ["unsigned", "replay", "bad_tag",
                                                        "wrong_key"]
        counts = agent.verifier.summary()
        assert counts["accepted"] == 1 and counts["replay"] == 1 and counts["wrong_key"] == 1
        assert refusals[-1].data["counts"]["wrong_key"] == 1
        assert all(a.plan_version == 1 for a in acks)  # nothing forged was ever acknowledged
        # heartbeats: the station's are taken; an unsigned one is refused
        before = agent.verifier.summary()["accepted"]
        mine_hb = gs.heartbeat_event()
        ground.publish_event(mine_hb)
        deadline = time.monotonic() + 10.0
        while agent.heartbeat is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert agent.heartbeat is not None and agent.heartbeat.boot == gs.boot
        assert agent.verifier.summary()["accepted"] == before + 1
        fake = BusEvent(vehicle=proto.FLEET_KEY, kind="ground_heartbeat",
                        data={"sent_wall": time.time(), "land": True})
        intruder.publish_event(fake)
        assert wait(lambda: any(e.data["what"] == HEARTBEAT for e in refusals))
        assert not agent.heartbeat.land  # the forged "land now" was not taken
    finally:
        for b in buses:
            b.close()


def test_agent_cli_refuses_a_bad_session_key_in_one_line(tmp_path: Path, plan, capsys) -> None:
    from executor.cli.main import main
    from planning.plan_io import write_plan

    path = write_plan(plan, tmp_path / "plan.mcap")
    bad = tmp_path / "short.key"
    bad.write_text("abcd\n")
    code = main(["agent", "--vehicle", "uav1", "--autopilot", "udpin://127.0.0.1:1",
                 "--mission", str(path), "--session", "s1", "--session-key", str(bad)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "--session-key" in err and "short.key" in err
