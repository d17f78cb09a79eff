"""The flight's links to the outside, on the mocks with the monitor ON (issue 11, issue 14): a
pymavlink ground control station on loopback sees every vehicle through ``--gcs``, its commands
are dropped without ``--gcs-control`` and obeyed with it (a pilot takeover the executor leaves
alone); a datagram from another address claiming a vehicle is one warning event; a fleet meant
to be signed is refused when a vehicle answers unsigned; the demo flies signed.

Ports: a block per test from tests/ports.py: mocks at base + i, the test's bus at base + 50,
its GCS at base + 60.
"""

from __future__ import annotations

import os
import re
import socket
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from fly_support import fly_watched, mission_on_ports, out_and_back_plan, taskless
from ports import free_block
from pymavlink import mavutil

from executor.cli.main import main
from executor.flight.flight import FlightOptions, signing_configs
from executor.log.flightlog import read_flight_log
from vehicles.signing import write_key

pytestmark = pytest.mark.slow
SPEEDUP = 5.0
BUS_OFFSET = 50
GCS_OFFSET = 60
PX4_LOITER = (1.0, 4.0, 3.0)  # DO_SET_MODE: custom, AUTO, LOITER
PX4_LAND = (1.0, 4.0, 6.0)


class Gcs:
    """A QGroundControl stand-in: listens on ``udpin:127.0.0.1:PORT``, sends a GCS heartbeat
    twice a second, records what it hears per system id."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250,
                                               source_component=190, dialect="common")
        self.heard: dict[int, set[str]] = {}
        self.acks: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb and self.conn.address is not None:
                try:
                    self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                                 mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                except OSError:
                    pass
                next_hb = now + 0.5
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            self.heard.setdefault(msg.get_srcSystem(), set()).add(msg.get_type())
            if msg.get_type() == "COMMAND_ACK":
                self.acks.append((msg.get_srcSystem(), msg.command, msg.result))

    def set_mode(self, sysid: int, params: tuple[float, ...]) -> None:
        self.conn.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                        *params, *(0.0,) * (7 - len(params)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


@pytest.mark.parametrize("control", [False, True])
def test_a_gcs_sees_every_vehicle_and_commands_only_with_gcs_control(tmp_path, control) -> None:
    base = free_block(70)
    plan = out_and_back_plan(taskless(mission_on_ports(base)))
    gcs = Gcs(base + GCS_OFFSET)
    sent: dict[str, float] = {}
    spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    spoof = fake.heartbeat_encode(mavutil.mavlink.MAV_TYPE_QUADROTOR,
                                  mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(fake)

    def setup(flight, monitor) -> None:
        def tick(t) -> None:
            if t.k is not None and t.k >= 40 and "mode" not in sent:  # t = 2 s
                sent["mode"] = flight.clock.now()
                gcs.set_mode(2, PX4_LOITER)
                for _ in range(5):  # "uav1" from another address: dropped, reported once
                    spoofer.sendto(spoof, ("127.0.0.1", base))
            if control and flight.phase in ("settle", "landing") and "land" not in sent:
                sent["land"] = flight.clock.now()
                gcs.set_mode(2, PX4_LAND)  # the pilot brings uav2 down
        flight.add_tick_callback(tick)

    try:
        result, flight, log, monitor, states = fly_watched(
            plan, SPEEDUP, tmp_path, base + BUS_OFFSET, setup=setup,
            flight_kwargs={"gcs_urls": [f"udpout://127.0.0.1:{base + GCS_OFFSET}"],
                           "gcs_control": control})
    finally:
        gcs.close()
        spoofer.close()
    # every vehicle, with its own system id, its heartbeat and position, reached the GCS
    for sysid in (1, 2, 3):
        heard = gcs.heard.get(sysid, set())
        assert "HEARTBEAT" in heard and {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"} & heard, \
            (sysid, heard)
    (spoofed,) = log.events_of("link_spoof_suspected", "uav1")
    assert spoofed.level == "warning"
    v2 = log.vehicles["uav2"]
    if not control:
        (dropped,) = log.events_of("gcs_refused")
        assert "COMMAND_LONG MAV_CMD_DO_SET_MODE dropped" in dropped.text
        assert result.ok and not result.lost, (result.problems, result.lost)
        during = [m for t, m in zip(v2.t, v2.mode, strict=True) if 0.0 <= t <= 12.0]
        assert during and set(during) == {"OFFBOARD"}, set(during)
    else:
        routed = [e for e in log.events_of("gcs_routed") if e.vehicle == "uav2"]
        assert routed and "pilot takeover" in routed[0].text
        assert result.lost == ["uav2"], result.lost
        (lost,) = log.events_of("offboard_lost", "uav2")
        assert "pilot takeover from the GCS" in lost.text
        assert "AUTO.LOITER" in v2.mode
        assert not log.events_of("recover", "uav2")  # the pilot's: the executor keeps off
        assert "land" in sent
    for s in states.values():
        assert s.safe, s.describe()


def test_a_fleet_meant_to_be_signed_is_refused_when_a_vehicle_answers_unsigned(
        tmp_path) -> None:
    base = free_block(70)
    key = tmp_path / "fleet.key"
    write_key(key)
    plan = out_and_back_plan(mission_on_ports(base))
    signing = signing_configs(plan.mission, fleet_key=key)
    result, _flight, log, _m, states = fly_watched(
        plan, SPEEDUP, tmp_path, base + BUS_OFFSET,
        signing_keys={"uav1": str(key), "uav3": str(key)},  # uav2's mock has no key
        flight_kwargs={"signing": signing}, options=FlightOptions(connect_timeout=3.0))
    assert not result.ok and result.stage in ("connect", "preflight"), result
    text = "; ".join(result.problems)
    assert "uav2: answers unsigned" in text and "executor keys provision" in text, text
    assert not re.search(r"uav[13]: answers", text), text
    for v in log.vehicles.values():
        assert not any(c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM" for c in v.commands)
    assert all(s.safe for s in states.values())


def test_the_demo_flies_with_signing_on(tmp_path: Path, capsys) -> None:
    """``executor demo --signing-key FILE``: the mocks and the executor share the key; every
    link verified the vehicle's signatures, nothing unsigned was accepted; SATISFIED, every
    mock disarmed on the ground."""
    key = tmp_path / "demo.key"
    write_key(key)
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out), "--signing-key", str(key), "--speedup", "4",
                 "--no-tui", "--no-gust", "--base-port", str(free_block(70))])
    text = " ".join(capsys.readouterr().out.split())
    assert code == 0, text
    assert "signed" in text and "verdict: SATISFIED" in text
    assert text.count("disarmed, on ground") == 3, text
    log = read_flight_log(out / "flight.mcap")
    for vid, v in log.vehicles.items():
        last = v.link[-1]
        assert last["signing"] is True and last["signed_received"] > 100, (vid, last)
        assert last["unsigned_dropped"] == 0, (vid, last)
