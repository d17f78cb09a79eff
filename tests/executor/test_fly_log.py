"""The flight log: written in flushed chunks, readable when cut short, typed reader."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
from fly_support import mission_on_ports, out_and_back_plan

from executor.flightlog import FlightLogWriter, read_flight_log
from planning.trajectory import Plan
from vehicles.state import VehicleState


def _fill(w: FlightLogWriter, n: int, t0: float = 0.0) -> None:
    for i in range(n):
        t = t0 + 0.05 * i
        w.state("uav1", VehicleState("uav1", position=np.array([t, 1.0, 2.0]),
                                     velocity=np.zeros(3), mode="OFFBOARD", armed=True), t)
        enu = np.array([t, 1.0, 2.0, 0, 0, 0, 0, 0, 0, 0.5])
        w.setpoint("uav1", i, t, "mission", enu, enu[[1, 0, 2, 4, 3, 5, 7, 6, 8, 9]])


def test_complete_log_reads_back(tmp_path: Path) -> None:
    plan = out_and_back_plan(mission_on_ports(16290))
    path = tmp_path / "f.mcap"
    with FlightLogWriter(path) as w:
        w.meta(mission="wind_turbine")
        w.plan(plan)
        w.event("mission_start", "go", t_mission=1.0, clock_offset=1.0)
        _fill(w, 50, t0=1.0)
        w.operator("interrupt", level=1)
    log = read_flight_log(path)
    assert not log.truncated and log.version == 1 and log.mission_start == 1.0
    v = log.vehicles["uav1"]
    assert np.allclose(v.t, 0.05 * np.arange(50))  # mission time = clock - offset
    assert v.position.shape == (50, 3) and v.setpoint_ned.shape == (50, 10)
    assert v.mode[0] == "OFFBOARD" and v.armed.all()
    assert isinstance(log.plan, Plan)
    assert np.allclose(log.plan.trajectories["uav2"].p, plan.trajectories["uav2"].p)
    assert log.events_of("mission_start")[0].t == 0.0
    assert log.operator[0]["action"] == "interrupt"


def test_log_cut_short_is_readable_to_its_last_flushed_chunk(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    w = FlightLogWriter(path, flush_period=0.2)
    try:
        w.event("mission_start", "go", clock_offset=0.0)
        _fill(w, 200)
        time.sleep(0.6)  # more than one flush period: everything so far is on disk
        _fill(w, 5, t0=100.0)  # not flushed yet (or partially)
        cut = tmp_path / "cut.mcap"
        shutil.copy(path, cut)  # what a SIGKILL right now would leave
    finally:
        w.close()
    log = read_flight_log(cut)
    assert log.truncated
    assert len(log.vehicles["uav1"].t) >= 200
    # cutting further, mid-chunk, still reads what came before
    data = cut.read_bytes()
    half = tmp_path / "half.mcap"
    half.write_bytes(data[: len(data) // 2])
    log2 = read_flight_log(half)
    assert log2.truncated and 0 < len(log2.vehicles["uav1"].t) < 200
    assert not read_flight_log(path).truncated
