"""Bus payload limits, origin (station/session) and the own-session filter (issue #11 §2-4).

Live tests use the unauthenticated loopback bus on ports from tests/ports.py (one per test).
"""

from __future__ import annotations

import json
import logging
import math
import socket
import time
from types import SimpleNamespace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ports import free_port

from executor.bus.bus import (
    DEFAULT_ENDPOINT,
    Bus,
    StatusCache,
    default_station_id,
    key_expr,
    new_session_id,
    status_contradicts,
    zenoh_config_dict,
)
from executor.bus.messages import (
    MAX_JSON_DEPTH,
    MAX_PAYLOAD_BYTES,
    BusEvent,
    BusMessageError,
    PayloadRejected,
    TrajectoryMessage,
    VehicleStatus,
    check_payload,
    decode,
    json_depth_exceeds,
)

DEEP = b"[" * 200_000
DEEP_OBJECT = b'{"schema":"stlfleet.status/1","vehicle":"d1","battery":' + b'{"a":' * 200_000


def _status(vehicle: str = "d1", x: float = 0.0, mode: str = "OFFBOARD") -> VehicleStatus:
    return VehicleStatus(vehicle, 1.0, (x, 0.0, 2.0), (1.0, 0.0, 0.0), mode, True,
                         landed="IN_AIR")


def _wait(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return bool(predicate())


def _valid_status_json(**extra) -> str:
    data = json.loads(_status().to_json())
    data.update(extra)
    return json.dumps(data)


# --------------------------------------------------------------------------- before decoding


@pytest.mark.parametrize("payload, reason", [
    (DEEP, "depth"),
    (DEEP_OBJECT, "depth"),
    (b'{"a":' + b"[" * (MAX_JSON_DEPTH + 1) + b"]" * (MAX_JSON_DEPTH + 1) + b"}", "depth"),
    (b"\xff\xfe{}", "utf8"),
    (b'{"schema":"stlfleet.status/1","vehicle":"d\xc3"}', "utf8"),
    (b"{" + b" " * (MAX_PAYLOAD_BYTES["plan"] + 1) + b"}", "size"),
    (b'{"schema":"stlfleet.status/1","seq":' + b"9" * 5000 + b"}", "json"),
    (_valid_status_json().replace('"yaw": null', '"yaw": NaN').encode(), "json"),
    (b'{"schema": "stlfleet.status/1", ', "json"),
])
def test_bombs_are_refused_before_decoding_with_one_error_type(payload: bytes,
                                                               reason: str) -> None:
    for reader in (decode, VehicleStatus.from_json, BusEvent.from_json,
                   TrajectoryMessage.from_json):
        with pytest.raises(PayloadRejected) as err:  # never RecursionError or another error
            reader(payload)
        # a 200 000-deep payload is also larger than a status or event may be
        expected = {reason, "size"} if len(payload) > MAX_PAYLOAD_BYTES["status"] else {reason}
        assert err.value.reason in expected
        assert isinstance(err.value, BusMessageError) and "\n" not in str(err.value)
        assert len(str(err.value)) < 200


def test_each_kind_has_its_own_size_limit() -> None:
    padding = " " * (MAX_PAYLOAD_BYTES["status"] + 10)
    big_status = _valid_status_json()[:-1] + f',"pad":"{padding}"}}'
    with pytest.raises(PayloadRejected, match="65536"):
        VehicleStatus.from_json(big_status)
    assert decode(big_status).vehicle == "d1"  # decode() only knows the largest limit
    with pytest.raises(PayloadRejected):
        check_payload(big_status, max_bytes=MAX_PAYLOAD_BYTES["status"])


def test_depth_check_counts_brackets_outside_strings_only() -> None:
    inside = '"' + "[" * 100 + '\\"' + "{" * 100 + '"'
    assert not json_depth_exceeds('{"a":[' + inside + "]}")
    assert json_depth_exceeds("[" * 33 + "]" * 33) and not json_depth_exceeds("[" * 32 + "]" * 32)
    plan = TrajectoryMessage("d1", 1, "x", [0.1 * k for k in range(500)],
                             [(1.0, 2.0, 3.0)] * 500, [(0.0, 0.0, 0.0)] * 500,
                             [(0.0, 0.0, 0.0)] * 500, [0.0] * 500)
    assert not json_depth_exceeds(plan.to_json())  # a real plan: depth 3
    assert TrajectoryMessage.from_json(plan.to_json()) == plan


def test_depth_check_of_large_payloads_is_vectorised_and_agrees() -> None:
    """Above 256 KiB the scan runs vectorised (numpy); it must agree with the plain one."""
    from executor.bus.messages import _depth_numpy

    n = 5000
    plan = TrajectoryMessage("d1", 1, 'a "quoted" [reason] \\', [0.05 * k for k in range(n)],
                             [(1.234567, 2.345678, 3.456789)] * n, [(0.0, 0.0, 0.0)] * n,
                             [(0.0, 0.0, 0.0)] * n, [0.0] * n).to_json()
    assert len(plan) > 256 * 1024 and _depth_numpy(plan.encode()) == 3
    assert not json_depth_exceeds(plan.encode()) and not json_depth_exceeds(plan)
    hidden = plan[:-1] + ',"x":"' + r'\\\"' + "[" * 100 + '"}'  # brackets inside a string
    assert json.loads(hidden)["x"].startswith('\\"[')  # escaped backslash, escaped quote
    assert _depth_numpy(hidden.encode()) == 3 and not json_depth_exceeds(hidden.encode())
    deep = plan[:-1] + ',"x":' + "[" * 40 + "]" * 40 + "}"
    assert _depth_numpy(deep.encode()) == 41 and json_depth_exceeds(deep.encode())
    # closing brackets inside a string cannot mask real nesting
    masked = plan[:-1] + ',"x":"' + "]" * 100 + '","y":' + "[" * 40 + "]" * 40 + "}"
    assert json_depth_exceeds(masked.encode()) and json_depth_exceeds(masked)
    with pytest.raises(PayloadRejected, match="deeper"):
        TrajectoryMessage.from_json(masked.encode())


def test_non_finite_and_huge_numbers_become_unknown_not_errors() -> None:
    text = _valid_status_json(yaw=111.0, position=[111.0, 222.0, 2.0],
                              battery={"voltage_v": 10**400})  # 1e999 is not JSON-writable
    text = text.replace("111.0", "1e999").replace("222.0", "-1e999")
    s = VehicleStatus.from_json(text)
    assert s.yaw is None and math.isnan(s.position[0]) and s.battery.voltage_v is None
    with pytest.raises(BusMessageError, match="'seq'"):
        VehicleStatus.from_json(_valid_status_json(seq=2**70))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.binary(max_size=300),
                 st.text(max_size=300).map(str.encode),
                 st.recursive(st.none() | st.booleans() | st.floats() | st.integers() |
                              st.text(max_size=10),
                              lambda c: st.lists(c, max_size=4) |
                              st.dictionaries(st.text(max_size=8), c, max_size=4),
                              max_leaves=30).map(lambda o: json.dumps(o).encode())))
def test_fuzz_decoders_raise_only_bus_message_error(payload: bytes) -> None:
    for reader in (decode, VehicleStatus.from_json, BusEvent.from_json,
                   TrajectoryMessage.from_json):
        try:
            reader(payload)
        except BusMessageError:
            pass


# --------------------------------------------------------------------------- live: bombs


@pytest.mark.timeout(120)
def test_bombs_on_the_bus_are_dropped_counted_and_reported_once(
        caplog: pytest.LogCaptureFixture) -> None:
    ep = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    import zenoh

    bombs = {
        "deep": DEEP,  # 200 kB: larger than a status or event may be
        "deep_object": DEEP_OBJECT,
        "deep_small": b"[" * 60_000,  # within every size limit: refused for its depth
        "utf8": b'{"schema":"stlfleet.status/1","vehicle":"\xff"}',
        "huge": b"{" + b" " * (MAX_PAYLOAD_BYTES["plan"] + 100) + b"}",
    }
    caplog.set_level(logging.DEBUG, logger="executor.bus.bus")
    with Bus.open("bombs", listen=[ep], connect=[]) as attacker, \
            Bus.open("bombs", connect=[ep], listen=[]) as victim:
        statuses: list[VehicleStatus] = []
        events: list[BusEvent] = []
        plans: list[TrajectoryMessage] = []
        raw: list[str] = []
        rejects: list[tuple[str, str]] = []
        victim.add_reject_listener(lambda key, reason, text: rejects.append((key, reason)))
        victim.subscribe_status(statuses.append)
        victim.subscribe_events(events.append)
        victim.subscribe_plans(plans.append)
        victim.subscribe_raw(lambda k, text: raw.append(k), streams=("events",))
        for stream in ("status", "events", "plan"):
            assert attacker.wait_for_subscribers(["d1"], stream, timeout=20.0)
        for _round in range(3):
            for stream in ("status", "events", "plan"):
                for payload in bombs.values():
                    attacker.session.put(key_expr("bombs", "d1", stream), payload,
                                         congestion_control=zenoh.CongestionControl.BLOCK)
        # then genuine messages: they must still arrive, after every bomb
        attacker.publish_status(_status())
        attacker.publish_event(BusEvent("d1", "info", "after the bombs"))
        attacker.publish_plan(TrajectoryMessage("d1", 1, "initial", [0.0], [(0, 0, 1)],
                                                [(0, 0, 0)], [(0, 0, 0)], [0.0]))
        assert _wait(lambda: statuses and events and plans and raw, 30.0)
        assert len(statuses) == len(events) == len(plans) == 1 and len(raw) == 1
        # per round, for the status, events (typed and raw subscriber) and plan subscribers:
        # the two large deep ones are over the 64 kB status/event limit (size), under the plan
        # one (depth); deep_small is depth everywhere; huge is size everywhere
        expected = {"size": 3 * (3 * 3 + 1), "depth": 3 * (3 + 3), "utf8": 3 * 4}
        assert _wait(lambda: victim.drop_counts() == expected, 30.0), victim.drop_counts()
        # reported once per (key, reason); repeats are counted only
        assert len(rejects) == len(set(rejects))
        assert {r for _k, r in rejects} == {"depth", "utf8", "size"}
        warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
        assert len(warnings) == len(rejects)
    text = caplog.text
    assert "RecursionError" not in text and "Traceback" not in text
    assert "unexpected error" not in text


# --------------------------------------------------------------------------- sessions


def test_every_message_carries_station_and_session() -> None:
    sid = new_session_id()
    assert len(sid) == 16 and int(sid, 16) >= 0 and new_session_id() != sid
    assert default_station_id()
    s = _status()
    s.station, s.session = "gs1", "abc"
    data = json.loads(s.to_json())
    assert (data["station"], data["session"]) == ("gs1", "abc")
    back = VehicleStatus.from_json(s.to_json())
    assert (back.station, back.session) == ("gs1", "abc")
    old = json.loads(_status().to_json())
    del old["station"], old["session"]  # a writer from before the fields: still readable
    assert VehicleStatus.from_json(json.dumps(old)).session == ""


def test_status_cache_keeps_sessions_apart() -> None:
    cache = StatusCache()
    a, b = _status(x=1.0), _status(x=9.0)
    a.session, b.session = "mine", "forged"
    a.mission = b.mission = "m"
    cache.update(a, received_mono=1.0)
    cache.update(b, received_mono=2.0)
    assert len(cache.snapshot()) == 2
    assert cache.get("d1", "m", session="mine").status.position[0] == 1.0
    assert cache.get("d1", "m").status.position[0] == 9.0  # newest of any session
    small = StatusCache(max_entries=2)
    for i in range(5):
        s = _status(f"v{i}")
        small.update(s)
    assert len(small) == 2 and small.overflow == 3


@pytest.mark.timeout(120)
def test_forged_status_from_another_session_is_ignored_by_the_filters() -> None:
    """The issue's attack: a status saying the vehicle is disarmed, 5 m off. The session
    filter ignores another session; the own filter also ignores a forger who copies the
    session id, and a replay of a genuine message."""
    ep = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    with Bus.open("sess", listen=[ep], connect=[], station="gs1",
                  session_id="flight1") as ground, \
            Bus.open("sess", connect=[ep], listen=[], station="evil") as forger:
        assert (ground.station, ground.session_id) == ("gs1", "flight1")
        by_session, by_own, everything = [], [], []
        ground.subscribe_status(by_session.append, session=ground.session_id)
        ground.subscribe_status(by_own.append, own=True)
        own_cache = ground.status_cache(own=True)
        ground.subscribe_status(everything.append)
        captured: list[bytes] = []
        forger.session.declare_subscriber(key_expr("sess", "d1", "status"),
                                          lambda s: captured.append(s.payload.to_bytes()))
        assert forger.wait_for_subscribers(["d1"], timeout=20.0)
        assert ground.wait_for_subscribers(["d1"], timeout=20.0)

        sent = []

        def genuine() -> bool:  # until the forger's subscription has reached the ground
            ground.publish_status(_status("d1", 0.0, "GENUINE"))
            sent.append(1)
            return bool(captured)

        assert _wait(genuine, 20.0)
        k = len(sent)
        genuine_payload = captured[0]
        assert json.loads(genuine_payload)["session"] == "flight1"
        assert ground.is_own(genuine_payload) and not forger.is_own(genuine_payload)

        lost = VehicleStatus("d1", 1.0, (5.0, 0.0, 2.0), (0, 0, 0), "FORGED", False)
        forger.publish_status(lost)  # its own session
        copied = json.loads(lost.to_json())  # copies the victim's session and station
        copied.update(mission="sess", session="flight1", station="gs1", seq=999)
        forger.session.put(key_expr("sess", "d1", "status"), json.dumps(copied))
        tagged = json.loads(genuine_payload)  # a genuine tag on altered content
        tagged.update(mode="FORGED", armed=False)
        forger.session.put(key_expr("sess", "d1", "status"),
                           json.dumps(tagged, separators=(",", ":")))
        forger.session.put(key_expr("sess", "d1", "status"), genuine_payload)  # a replay
        ground.publish_status(_status("d1", 0.0, "MARK"))
        assert _wait(lambda: any(s.mode == "MARK" for s in by_own)
                     and sum(s.mode == "FORGED" for s in everything) == 3
                     and sum(s.mode == "GENUINE" for s in everything) == k + 1
                     and len(by_session) == k + 4
                     and ground.drop_counts().get("foreign") == 6
                     and ground.drop_counts().get("replay") == 2, 20.0), \
            (ground.drop_counts(), [s.mode for s in everything])
        # the session filter separates flights but does not authenticate: a forger who copies
        # the session id passes it (the monitor must use own=True)
        assert sorted(s.mode for s in by_session) == ["FORGED", "FORGED"] + \
            ["GENUINE"] * (k + 1) + ["MARK"]
        # own=True: only what this bus published, once, in order
        assert [s.mode for s in by_own] == ["GENUINE"] * k + ["MARK"]
        assert own_cache.get("d1").status.mode == "MARK" and own_cache.get("d1").count == k + 1
        # forged (own session), copied session, re-tagged: x2 (own subscription + own cache)
        assert ground.drop_counts() == {"foreign": 6, "replay": 2, "session": 1}


def test_status_contradicts_own_telemetry() -> None:
    link = SimpleNamespace(vehicle_id="d1", armed=True, position=(0.0, 0.0, 2.0),
                           velocity=(1.0, 0.0, 0.0), landed=SimpleNamespace(name="IN_AIR"),
                           mode="OFFBOARD")
    assert status_contradicts(_status("d1", 0.5), link) is None
    assert "position" in status_contradicts(_status("d1", 5.0), link)
    assert status_contradicts(_status("d1", 5.0), link, dt_s=5.0) is None  # 1 m + 1 m/s * 5 s
    disarmed = _status("d1", 0.0)
    disarmed.armed = False
    assert status_contradicts(disarmed, link).startswith("armed")
    landed = _status("d1", 0.0)
    landed.landed = "ON_GROUND"
    assert status_contradicts(landed, link).startswith("landed")
    assert status_contradicts(_status("d2", 0.0), link).startswith("vehicle")
    hold = _status("d1", 0.0, "HOLD")
    assert status_contradicts(hold, link) is None
    assert status_contradicts(hold, link, check_mode=True).startswith("mode")
    unknown = SimpleNamespace(vehicle_id="d1", armed=None, position=None)
    assert status_contradicts(_status("d1", 99.0), unknown) is None
    # the real telemetry type of the vehicle layer
    import numpy as np

    from vehicles.state import LandedState, VehicleState

    state = VehicleState("d1", position=np.array([0.2, 0.0, 2.0]), velocity=np.zeros(3),
                         armed=True, landed=LandedState.IN_AIR, mode="OFFBOARD")
    assert status_contradicts(_status("d1", 0.0), state) is None
    import dataclasses

    disarmed_link = dataclasses.replace(state, armed=False)
    assert status_contradicts(_status("d1", 0.0), disarmed_link) == "armed: bus True, link False"


# --------------------------------------------------------------------------- defaults


def test_loopback_default_needs_no_configuration() -> None:
    cfg = zenoh_config_dict()
    assert "access_control" not in cfg and "tls" not in cfg["transport"]["link"]
    assert cfg["scouting"]["multicast"]["enabled"] is False and cfg["mode"] == "peer"
    assert cfg["transport"]["link"]["rx"]["max_message_size"] > MAX_PAYLOAD_BYTES["plan"]
    assert DEFAULT_ENDPOINT == "tcp/127.0.0.1:7447"
    rendezvous = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    with Bus.open("plain", rendezvous=rendezvous) as fly, \
            Bus.open("*", connect=[rendezvous], mode="client") as watch:
        assert not fly.secure and fly.station == default_station_id()
        cache = watch.status_cache()
        assert fly.wait_for_subscribers(["d1"], timeout=20.0)

        def seen() -> bool:
            fly.publish_status(_status())
            return cache.get("d1", "plain") is not None

        assert _wait(seen, 20.0)
        c = cache.get("d1", "plain")
        assert (c.station, c.session) == (fly.station, fly.session_id)


def test_watch_shows_station_session_and_no_terminal_escapes() -> None:
    from rich.console import Console

    from executor.bus.bus import EventLog
    from executor.cli.commands.watch import render

    cache = StatusCache()
    s = _status("d1")
    s.mission, s.station, s.session = "m", "gs1", "0123456789abcdef"
    s.mode = "\x1b[2J[bold]EVIL\x07"
    cache.update(s)
    events = EventLog()
    events.append(BusEvent("d1", "info", "\x1b]0;title\x07 hi", station="gs1"))
    console = Console(record=True, width=200, force_terminal=True)
    console.print(render(cache, events, title="t"))
    out = console.export_text(styles=True)
    assert "gs1/01234567" in out and "station/session" in out
    assert "\x1b[2J" not in out and "\x1b]0" not in out and "[bold]EVIL" in out
