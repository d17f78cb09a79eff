"""The Zenoh status bus: message format, caches, pub/sub across processes and via a router.

Networking is loopback only, on ports from tests/ports.py (one per test, so tests never share a
bus).
"""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from ports import free_port

from executor.bus.bus import (
    DEFAULT_ENDPOINT,
    Bus,
    EventLog,
    StatusCache,
    is_loopback_endpoint,
    key_expr,
    parse_key,
    status_from_state,
    validate_endpoint,
    zenoh_config,
    zenoh_config_dict,
)
from executor.bus.messages import (
    Battery,
    BusEvent,
    BusMessageError,
    EventKind,
    LinkHealth,
    Progress,
    Severity,
    TrajectoryMessage,
    VehicleStatus,
    decode,
)
from planning.trajectory import VehicleTrajectory

VEHICLES = ("d1", "d2", "d3")


def _status(vehicle: str, t: float, k: int = 0) -> VehicleStatus:
    return VehicleStatus(
        vehicle=vehicle, t_mission=t,
        position=(math.cos(t) + k, math.sin(t), 2.0), velocity=(-math.sin(t), math.cos(t), 0.0),
        mode="OFFBOARD", armed=True, yaw=0.5,
        battery=Battery(15.8, 3.1, 80.0 - k), link=LinkHealth(0.2, 1.5, 0.004, True),
        progress=Progress(2, 5, "T3", "T4"), plan_version=2, landed="IN_AIR",
    )


def _trajectory(vehicle: str = "d1", n: int = 261) -> VehicleTrajectory:
    t = np.arange(n) * 0.05
    p = np.stack([np.cos(t), np.sin(t), 1.0 + 0.1 * t], axis=1)
    v = np.stack([-np.sin(t), np.cos(t), 0.1 + 0 * t], axis=1)
    a = np.stack([-np.cos(t), -np.sin(t), 0 * t], axis=1)
    return VehicleTrajectory(vehicle, t, p, v, a, np.arctan2(v[:, 1], v[:, 0]))


def _wait(predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("ZENOH_CONFIG", None)
    return env


# --------------------------------------------------------------------------- message format


def test_status_round_trip_and_schema() -> None:
    s = _status("d1", 1.25)
    data = json.loads(s.to_json())
    assert data["schema"] == "stlfleet.status/1"
    assert data["battery"]["remaining_pct"] == 80.0
    assert data["link"] == {"connected": True, "heartbeat_age_s": 0.2, "loss_pct": 1.5,
                            "latency_s": 0.004}
    assert VehicleStatus.from_json(s.to_json()) == s
    assert decode(s.to_json().encode()) == s


def test_event_and_plan_round_trip() -> None:
    e = BusEvent("d2", EventKind.MODE_CHANGE, "HOLD -> OFFBOARD", Severity.WARNING,
                 t_mission=3.5, data={"from": "HOLD", "to": "OFFBOARD", "x": np.float64(2)})
    back = BusEvent.from_json(e.to_json())
    assert (back.kind, back.severity, back.data["x"]) == ("mode_change", "warning", 2.0)
    assert isinstance(decode(e.to_json()), BusEvent)

    traj = _trajectory()
    msg = TrajectoryMessage.from_trajectory(traj, plan_version=3, reason="replan: d2 lost")
    back_plan = TrajectoryMessage.from_json(msg.to_json())
    assert back_plan == msg and len(back_plan) == 261
    t2 = back_plan.to_trajectory()
    np.testing.assert_array_equal(t2.p, traj.p)
    np.testing.assert_array_equal(t2.yaw, traj.yaw)


def test_non_finite_is_null_and_unknown_fields_are_ignored() -> None:
    s = _status("d1", 0.0)
    s.yaw = math.nan
    s.link.heartbeat_age_s = math.inf
    data = json.loads(s.to_json())  # strict JSON: no NaN/Infinity tokens
    assert data["yaw"] is None and data["link"]["heartbeat_age_s"] is None
    data["future_field"] = {"added": "in status/1.1"}
    data["schema"] = "stlfleet.status/1.1"  # minor versions are readable
    assert VehicleStatus.from_json(json.dumps(data)).vehicle == "d1"


@pytest.mark.parametrize("payload, field", [
    ('{"schema": "stlfleet.status/2", "vehicle": "d1"}', "schema"),
    ('{"schema": "stlfleet.event/1", "vehicle": "d1", "kind": "x"}', "schema"),
    ('{"schema": "stlfleet.status/1", "vehicle": "d1", "position": [1, 2]}', "position"),
    ('{"schema": "stlfleet.status/1", "position": [1, 2, 3], "velocity": [0, 0, 0]}',
     "vehicle"),
    ('{"schema": "stlfleet.status/1", "vehicle": "d1", "position": [0, 0, 0], '
     '"velocity": [0, 0, 0], "armed": "yes"}', "armed"),
    ("not json", "JSON"),
])
def test_bad_status_names_the_field(payload: str, field: str) -> None:
    with pytest.raises(BusMessageError, match=field):
        VehicleStatus.from_json(payload)


def test_bad_plans_are_refused() -> None:
    with pytest.raises(BusMessageError, match="'yaw'"):
        TrajectoryMessage("d1", 1, "x", [0.0, 0.1], [(0, 0, 0)] * 2, [(0, 0, 0)] * 2,
                          [(0, 0, 0)] * 2, [0.0])
    bad = json.loads(TrajectoryMessage.from_trajectory(_trajectory(n=3), 1, "x").to_json())
    bad["p"][1] = [0, "1", 0]
    with pytest.raises(BusMessageError, match="'p'"):
        TrajectoryMessage.from_json(json.dumps(bad))
    with pytest.raises(BusMessageError, match="severity"):
        BusEvent("d1", "info", severity="loud")


def test_status_from_vehicle_state_converts_units() -> None:
    from vehicles.link import LinkHealth as MavLinkHealth
    from vehicles.state import VehicleState

    state = VehicleState("d1", position=np.array([1.0, 2.0, 3.0]), velocity=np.zeros(3),
                         mode="OFFBOARD", armed=True, battery_voltage=15.9,
                         battery_remaining=0.8,
                         link=MavLinkHealth(True, math.inf, 100, 2, 0.02, 12.0, 0, 50))
    s = status_from_state(state, t_mission=4.0, plan_version=2)
    assert s.battery.remaining_pct == pytest.approx(80.0)
    assert s.link.loss_pct == pytest.approx(2.0) and s.link.latency_s == pytest.approx(0.012)
    assert s.link.heartbeat_age_s is None and s.link.connected is True
    unknown = json.loads(status_from_state(VehicleState("d2"), t_mission=None).to_json())
    assert unknown["position"] == [None, None, None]


# --------------------------------------------------------------------------- keys and config


def test_keys_and_endpoints() -> None:
    assert key_expr("wind_turbine", "d1", "status") == "stlfleet/wind_turbine/d1/status"
    assert parse_key("stlfleet/m/d2/plan") == ("m", "d2", "plan")
    assert parse_key("other/m/d2/plan") is None
    with pytest.raises(ValueError, match="vehicle"):
        key_expr("m", "d/1", "status")
    validate_endpoint("tcp/127.0.0.1:7447")
    validate_endpoint("tcp/[::1]:7447")
    for bad in ("127.0.0.1:7447", "tcp/127.0.0.1", "tcp/host:99999", ""):
        with pytest.raises(ValueError):
            validate_endpoint(bad)
    assert is_loopback_endpoint("tcp/127.0.0.1:1") and is_loopback_endpoint("tcp/[::1]:1")
    assert not is_loopback_endpoint("tcp/0.0.0.0:7447")
    assert not is_loopback_endpoint("tcp/192.168.1.2:7447")


def test_config_defaults_are_loopback_without_multicast() -> None:
    cfg = zenoh_config_dict("peer", ["tcp/127.0.0.1:0"], [DEFAULT_ENDPOINT])
    assert cfg["scouting"]["multicast"]["enabled"] is False
    assert cfg["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    assert all(is_loopback_endpoint(e) for e in DEFAULT_ENDPOINT.split())
    z = zenoh_config("router", [DEFAULT_ENDPOINT], [])
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("listen/endpoints")) == [DEFAULT_ENDPOINT]
    assert json.loads(z.get_json("mode")) == "router"


# --------------------------------------------------------------------------- caches


def test_status_cache_rate_seq_gaps_and_decay() -> None:
    clock = [100.0]
    cache = StatusCache(window_s=2.0, clock=lambda: clock[0], wall_clock=lambda: 1000.0)
    for i in range(30):  # 10 Hz, seq 3 missing
        if i == 3:
            clock[0] += 0.1
            continue
        s = _status("d1", i * 0.1)
        s.seq, s.wall_time, s.mission = i, 999.99, "m"
        cache.update(s)
        clock[0] += 0.1
    c = cache.get("d1")
    assert c is not None and c.count == 29 and c.missed == 1
    assert c.rate_hz == pytest.approx(10.0, rel=0.1)
    assert c.latency_s == pytest.approx(0.01)
    assert cache.vehicles() == ["d1"] and cache.get("d1", mission="other") is None
    clock[0] += 5.0  # silent vehicle: the rate decays to zero, the status stays
    assert cache.rate("d1") == 0.0 and cache.get("d1").age(clock[0]) == pytest.approx(5.1)


def test_watch_render_shows_vehicles_and_events() -> None:
    import io

    from rich.console import Console

    from executor.cli.commands.watch import render

    cache, events = StatusCache(), EventLog()
    for k, v in enumerate(VEHICLES):
        cache.update(_status(v, 1.0, k))
    events.append(BusEvent("d2", EventKind.REPLAN, "d3 lost: replanning", Severity.WARNING,
                           t_mission=4.2))
    console = Console(width=160, record=True, file=io.StringIO())
    console.print(render(cache, events, title="test"))
    text = console.export_text()
    for needle in ("d1", "d2", "d3", "OFFBOARD", "80%", "2/5 T3→T4", "v2", "replan",
                   "d3 lost: replanning", "E N U [m]"):
        assert needle in text


def test_cli_bad_input_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    from executor.cli.main import main

    assert main(["watch", "--bus", "nonsense", "--once"]) == 2
    assert main(["watch", "--mission", "a/b", "--once"]) == 2
    assert main(["bus", "--listen", "tcp/127.0.0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "nonsense" in err[0] and "--mission" in err[1]


# --------------------------------------------------------------------------- live bus

SUBSCRIBER = r"""
import json, sys, threading, time
from executor.bus.bus import Bus

lock = threading.Lock()
times, seqs, latency = {}, {}, []

def on_status(s):
    now_wall, now = time.time(), time.monotonic()
    with lock:
        times.setdefault(s.vehicle, []).append(now)
        seqs.setdefault(s.vehicle, []).append(s.seq)
        latency.append(now_wall - s.wall_time)

bus = Bus.open(sys.argv[1], connect=[sys.argv[2]], listen=[])
bus.subscribe_status(on_status)
print("READY", flush=True)
expected = int(sys.stdin.readline().split()[1])  # "stop N": N messages per vehicle were sent
deadline = time.monotonic() + 5.0  # what is still in flight on a loaded machine may arrive
while time.monotonic() < deadline:
    with lock:
        if len(times) == 3 and all(len(t) >= expected for t in times.values()):
            break
    time.sleep(0.02)
bus.close()
with lock:
    lat = sorted(latency)
    out = {
        "counts": {v: len(t) for v, t in times.items()},
        "rates": {v: (len(t) - 1) / (t[-1] - t[0]) for v, t in times.items() if len(t) > 1},
        "seqs": seqs,
        "latency_ms": {"p50": 1e3 * lat[len(lat) // 2], "max": 1e3 * lat[-1]} if lat else {},
    }
print(json.dumps(out), flush=True)
"""


@pytest.mark.timeout(60)
def test_separate_process_sees_every_vehicle_at_rate() -> None:
    """3 vehicles at 10 Hz for 2 s; a subscriber in another process gets all of them."""
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    rounds, period = 20, 0.1
    with Bus.open("fleettest", listen=[endpoint], connect=[]) as bus:
        proc = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, "fleettest", endpoint],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                env=_env())
        try:
            assert proc.stdout is not None and proc.stdin is not None
            assert proc.stdout.readline().strip() == "READY"
            assert bus.wait_for_subscribers(VEHICLES, timeout=10.0)
            start = time.monotonic()
            for i in range(rounds):
                for k, v in enumerate(VEHICLES):
                    bus.publish_status(_status(v, i * period, k))
                time.sleep(max(0.0, start + (i + 1) * period - time.monotonic()))
            out, _ = proc.communicate(f"stop {rounds}\n", timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
    report = json.loads(out.strip().splitlines()[-1])
    print("subscriber report:", {k: report[k] for k in ("counts", "rates", "latency_ms")})
    assert report["counts"] == {v: rounds for v in VEHICLES}
    for v in VEHICLES:
        assert report["seqs"][v] == list(range(rounds))
        assert report["rates"][v] >= 5.0  # the bus promises >= 5 Hz per vehicle


@pytest.mark.timeout(60)
def test_events_plans_and_bad_payloads_in_process() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    with Bus.open("inproc", listen=[endpoint], connect=[]) as pub, \
            Bus.open("inproc", connect=[endpoint], listen=[]) as sub:
        events: list[BusEvent] = []
        plans = sub.plan_cache()
        cache = sub.status_cache()
        raw: list[str] = []
        sub.subscribe_events(events.append)
        sub.subscribe_raw(lambda key, payload: raw.append(key), streams=("plan",))

        def broken(_status: VehicleStatus) -> None:
            raise RuntimeError("a buggy consumer must not break the bus")

        sub.subscribe_status(broken)
        assert pub.wait_for_subscribers(["d1"], "events") and \
            pub.wait_for_subscribers(["d1"], "plan") and pub.wait_for_subscribers(["d1"])

        pub.publish_event(BusEvent("d1", EventKind.FAILSAFE, "RTL", Severity.CRITICAL,
                                   t_mission=2.0, data={"reason": "battery"}))
        traj = _trajectory("d1")
        pub.publish_plan(TrajectoryMessage.from_trajectory(traj, 4, "replan: T3 moved"))
        pub.session.put(key_expr("inproc", "d1", "status"), b'{"schema": "garbage"}')
        pub.publish_status(_status("d1", 2.0))

        assert _wait(lambda: events and plans.get("d1") and cache.get("d1") and raw)
        e = events[0]
        assert (e.mission, e.vehicle, e.kind, e.severity, e.seq) == (
            "inproc", "d1", "failsafe", "critical", 0)
        assert e.data == {"reason": "battery"} and e.wall_time is not None
        plan = plans.get("d1")
        assert plan.plan_version == 4 and plan.reason == "replan: T3 moved"
        np.testing.assert_allclose(plan.to_trajectory().p, traj.p)
        assert raw == ["stlfleet/inproc/d1/plan"]
        got = cache.get("d1")
        assert got.count == 1 and got.status.position == _status("d1", 2.0).position
        with pytest.raises(ValueError, match="mission"):
            pub.publish_status(VehicleStatus("d1", 0.0, (0, 0, 0), (0, 0, 0), "X", False,
                                             mission="other"))
    assert pub.closed and sub.closed
    pub.close()  # idempotent


@pytest.mark.timeout(60)
def test_default_open_meshes_through_the_rendezvous() -> None:
    rendezvous = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    with Bus.open("auto", rendezvous=rendezvous) as host, \
            Bus.open("auto", rendezvous=rendezvous) as joiner, \
            Bus.open("*", connect=[rendezvous], mode="client") as watcher:
        assert host.listen == [rendezvous] and host.connect == []
        assert joiner.connect == [rendezvous]
        assert all(is_loopback_endpoint(e) for e in (*joiner.listen, *joiner.connect))
        host_cache, watch_cache = host.status_cache(), watcher.status_cache()
        assert joiner.wait_for_subscribers(["d7"], timeout=10.0)
        assert _wait(lambda: (joiner.publish_status(_status("d7", 0.0)) or True)
                     and host_cache.get("d7") and watch_cache.get("d7", "auto"))
        with pytest.raises(ValueError, match="cannot publish"):
            watcher.publish_status(_status("d7", 0.0))


def _lines(stream) -> queue.Queue[str]:
    q: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in stream:
            q.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return q


@pytest.fixture
def router() -> Iterator[tuple[str, subprocess.Popen[str], queue.Queue[str]]]:
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    proc = subprocess.Popen([sys.executable, "-m", "executor", "bus", "--listen", endpoint],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=_env())
    lines = _lines(proc.stdout)
    try:
        first = lines.get(timeout=20)
        assert f"listening on {endpoint}" in first, first
        yield endpoint, proc, lines
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


@pytest.mark.timeout(90)
def test_router_connects_nodes_that_only_know_the_router(router) -> None:
    endpoint, proc, lines = router
    # a vehicle-side peer and a ground-station client, neither listening on anything
    with Bus.open("routed", connect=[endpoint], listen=[]) as fly, \
            Bus.open("routed", connect=[endpoint], mode="client") as station, \
            Bus.open("routed", connect=[endpoint], mode="client") as dashboard:
        assert fly.listen == [] and station.listen == [] and dashboard.listen == []
        assert fly.info()["routers"] and fly.info()["peers"] == []
        cache = station.status_cache()
        seen_by_fly = fly.event_log()
        assert fly.wait_for_subscribers(["d1"], timeout=10.0)
        assert dashboard.wait_for_subscribers(["d9"], "events", timeout=10.0)
        fly.publish_status(_status("d1", 1.0))
        dashboard.publish_event(BusEvent("d9", EventKind.INFO, "operator note"))
        assert _wait(lambda: cache.get("d1") and seen_by_fly.recent())
        assert seen_by_fly.recent()[0].event.message == "operator note"

        # executor watch, a separate client process, sees the fleet through the router
        stop = threading.Event()

        def publish() -> None:
            i = 0
            while not stop.is_set():
                for k, v in enumerate(VEHICLES):
                    fly.publish_status(_status(v, 0.1 * i, k))
                i += 1
                stop.wait(0.1)

        threading.Thread(target=publish, daemon=True).start()
        try:
            watch = subprocess.run(
                [sys.executable, "-m", "executor", "watch", "--bus", endpoint, "--mission",
                 "routed", "--once", "--json", "--duration", "1.5"],
                capture_output=True, text=True, timeout=30, env=_env())
        finally:
            stop.set()
        assert watch.returncode == 0, watch.stderr
        seen = {json.loads(line)["vehicle"] for line in watch.stdout.splitlines()
                if json.loads(line)["schema"] == "stlfleet.status/1"}
        assert seen == set(VEHICLES)

    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0
    rest = []
    while not lines.empty():
        rest.append(lines.get())
    assert any("stopped" in line for line in rest), rest
