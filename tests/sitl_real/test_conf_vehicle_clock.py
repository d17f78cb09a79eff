"""The conformance bench's heading by the vehicle's own clock: ATTITUDE records received in
late bursts (a starved ground station) and a drifting SITL clock do not read as heading error;
a heading the vehicle really flew off the plan does."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from vehicle_clock import heading_by_vehicle_clock, receive_delays  # noqa: E402

from executor.log.flightlog import FlightLogWriter  # noqa: E402
from vehicles.state import Attitude, VehicleState  # noqa: E402

TS = 0.05
START = 7.0  # executor clock at mission time 0
RATE = math.radians(60.0)  # a 60°/s turn


def _log(path: Path, flown_offset_deg: float = 0.0) -> None:
    """A 6 s turn at 60°/s, flown exactly (plus ``flown_offset_deg`` from t = 3 s); ATTITUDE
    at 1/Ts by a vehicle clock 0.7 % slow, received with 2 ms of delay (loopback) except for a
    0.4 s stall at t = 2 s, after which the held samples arrive in a burst; the state samples
    hold the last record received, stamped when it was processed (as the executor logs them).
    Times are the executor's clock, as in a flight log (mission time 0 at ``START``)."""
    with FlightLogWriter(path) as w:
        w.meta(mission="clock")
        w.event("mission_start", "mission clock started", t_mission=START,
                clock_offset=START)
        n = int(6.0 / TS)
        sent = []  # (true time, boot s, ψ_enu)
        for i in range(n):
            t = i * TS
            psi = RATE * t + (math.radians(flown_offset_deg) if t >= 3.0 else 0.0)
            sent.append((t, 100.0 + 0.993 * t, psi))
            enu = np.array([0, 0, 2, 0, 0, 0, 0, 0, 0, RATE * t, RATE])
            w.setpoint("uav1", i, START + t, "mission", enu, enu)
        recv = [t + 0.002 if not 2.0 <= t < 2.4 else 2.42 + 0.001 * k
                for k, (t, _, _) in enumerate(sent)]
        for (_t, boot, psi), r in zip(sent, recv, strict=True):
            w.write_json("/vehicles/uav1/mavlink/ATTITUDE", "mavlink.ATTITUDE",
                         {"mavpackettype": "ATTITUDE", "time_boot_ms": round(boot * 1000),
                          "roll": 0.0, "pitch": 0.0, "yaw": math.pi / 2 - psi,
                          "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": -RATE,
                          "t": START + r})
            w.state("uav1", VehicleState("uav1", position=np.array([0.0, 0.0, 2.0]),
                                         velocity=np.zeros(3), attitude=Attitude(0, 0, psi),
                                         mode="OFFBOARD", armed=True), START + r)


def test_late_bursts_and_clock_drift_are_not_heading_error(tmp_path):
    path = tmp_path / "f.mcap"
    _log(path)
    h = heading_by_vehicle_clock(path)["uav1"]
    assert h["heading_max_deg"] < 0.5, h  # the vehicle flew the plan exactly
    assert 0.3 < h["delay_max"] < 0.5  # the stall is seen as receive delay
    # what the executor's own samples show for the same flight: the stall as heading error
    from executor.log.reader import read_flight_log
    v = read_flight_log(path).vehicles["uav1"]
    ref = np.interp(v.t, v.setpoint_t, np.unwrap(v.setpoint_yaw))
    assert np.degrees(np.max(np.abs(np.asarray(v.yaw) - ref))) > 15.0


def test_a_heading_really_flown_off_the_plan_is_measured(tmp_path):
    path = tmp_path / "f.mcap"
    _log(path, flown_offset_deg=12.0)
    h = heading_by_vehicle_clock(path)["uav1"]
    assert 11.5 < h["heading_max_deg"] < 12.5 and h["heading_time_of_max"] >= 3.0


def test_receive_delays_follow_a_drifting_clock():
    t = np.arange(0.0, 30.0, 0.05)
    boot = 50.0 + 0.99 * t  # 1 % slow
    late = np.where((t > 10) & (t < 10.5), 0.3, 0.01)
    d = receive_delays(t + late, boot)
    assert np.all(d >= -1e-9)
    assert np.allclose(d, late - 0.01, atol=0.02)
