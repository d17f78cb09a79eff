"""The flight log: written in flushed chunks, readable when cut short, typed reader."""

from __future__ import annotations

import errno
import io
import os
import shutil
import stat
import time
from pathlib import Path

import numpy as np
import pytest
from fly_support import mission_on_ports, out_and_back_plan
from ports import free_block

from executor.log.flightlog import FlightLogWriter, read_flight_log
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
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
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


class _FillingDisk(io.RawIOBase):
    """A file that takes ``capacity`` bytes, then fails every write with ENOSPC (a full disk)."""

    def __init__(self, capacity: int) -> None:
        self.data = bytearray()
        self.capacity = capacity
        self.failures = 0

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:  # noqa: ANN001 - io signature
        if len(self.data) + len(b) > self.capacity:
            self.failures += 1
            raise OSError(errno.ENOSPC, "No space left on device")
        self.data += bytes(b)
        return len(b)

    def tell(self) -> int:
        return len(self.data)


def test_write_error_is_one_event_and_close_never_raises(tmp_path: Path, caplog) -> None:
    """--log on a nearly full disk: one error (not one traceback per message), the writer keeps
    accepting (the flight goes on), close() does not raise, the file reads up to the cut."""
    disk = _FillingDisk(capacity=40_000)
    errors: list[str] = []
    w = FlightLogWriter(tmp_path / "f.mcap", stream=disk, on_error=errors.append,
                        chunk_size=4096, flush_period=0.05)
    w.event("mission_start", "go", clock_offset=0.0)
    _fill(w, 2000)
    time.sleep(0.3)
    _fill(w, 500, t0=100.0)  # still accepted, dropped
    w.close()  # must not raise
    w.close()
    assert len(errors) == 1 and "No space left on device" in errors[0]
    assert w.error == errors[0] and w.dropped > 0
    assert disk.failures >= 1
    assert sum("No space left" in r.getMessage() for r in caplog.records) == 1
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(disk.data))
    log = read_flight_log(cut)
    assert log.truncated and 0 < len(log.vehicles["uav1"].t) < 2000


@pytest.mark.parametrize("target", ["full disk", "/dev/full"])
def test_unwritable_log_is_refused_at_preflight(target: str, tmp_path: Path) -> None:
    """What is queued at preflight (meta, plan) is written and fsync'ed first: a log that
    cannot be written stops the takeoff with one line naming the file."""
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    if target == "/dev/full":
        if not (os.path.exists("/dev/full") and stat.S_ISCHR(os.stat("/dev/full").st_mode)):
            pytest.skip("no /dev/full device here (the full-disk case covers the same path)")
        w = FlightLogWriter("/dev/full")
    else:
        w = FlightLogWriter(tmp_path / "f.mcap", stream=_FillingDisk(capacity=2000))
    try:
        w.meta(mission="wind_turbine")
        w.plan(plan)
        problems = w.preflight_problems(plan)
    finally:
        w.close()  # never raises
    assert len(problems) == 1 and "No space left on device" in problems[0]
    assert str(w.path) in problems[0]


def test_free_space_check_gives_the_figures(tmp_path: Path, monkeypatch) -> None:
    from executor.log import flightlog, size

    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    estimate = flightlog.estimate_log_bytes(plan.mission)
    monkeypatch.setattr(size, "free_bytes", lambda path: int(1.5 * estimate.total))
    problem = flightlog.log_space_problem(tmp_path / "f.mcap", plan.mission)
    assert problem is not None and "less than 2 x" in problem
    assert f"{len(plan.mission.vehicles)} vehicles" in problem and "MB free" in problem
    monkeypatch.setattr(size, "free_bytes", lambda path: int(2.1 * estimate.total))
    assert flightlog.log_space_problem(tmp_path / "f.mcap", plan.mission) is None
    with FlightLogWriter(tmp_path / "g.mcap") as w:  # a normal disk: no problem
        w.plan(plan)
        monkeypatch.undo()
        assert w.preflight_problems(plan) == []


def test_estimate_covers_a_measured_log(tmp_path: Path) -> None:
    """The estimate (rates x measured record sizes) is not below what a flight writes: a log
    synthesised at the driver's rates for the mission's whole horizon, plus the overhead."""
    from executor.log import flightlog
    from vehicles.driver import MSG, telemetry_rates

    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    mission = plan.mission
    estimate = flightlog.estimate_log_bytes(mission)
    path = tmp_path / "f.mcap"
    ts = mission.ts
    rates = telemetry_rates(ts)
    with FlightLogWriter(path) as w:
        w.meta(mission=mission.name)
        w.plan(plan)
        for vid in mission.vehicle_ids:
            n = int(estimate.seconds / ts)
            for i in range(n):
                t = i * ts
                state = VehicleState(vid, position=np.array([t, 1.0, 2.0]) + 1e-3 * i,
                                     velocity=np.array([0.5, 0.1, 0.0]), mode="OFFBOARD",
                                     armed=True)
                w.state(vid, state, t)
                enu = np.array([t, 1.0, 2.0, 0.5, 0.1, 0, 0, 0, 0, 0.5 + 1e-3 * i])
                w.setpoint(vid, i, t, "mission", enu, enu)
                # the two biggest MAVLink records at their rates
                if i % max(1, int(round(1 / (ts * rates[MSG["ATTITUDE"]])))) == 0:
                    w.write_json(f"/vehicles/{vid}/mavlink/ATTITUDE", "mavlink.ATTITUDE",
                                 {"mavpackettype": "ATTITUDE", "time_boot_ms": i * 50,
                                  "roll": 0.01 * i, "pitch": -0.002 * i, "yaw": 0.5,
                                  "rollspeed": 0.001, "pitchspeed": 0.0, "yawspeed": 0.0,
                                  "t": t})
    size = path.stat().st_size
    assert size < estimate.total, (size, estimate.describe())
    assert size > 0.1 * estimate.total  # and not absurdly above it


def test_plan_channels_are_stamped_at_the_flights_start(tmp_path: Path) -> None:
    """Plan channels used to be written at log time 0: a log spanning 1970 to now."""
    from mcap.reader import make_reader

    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    path = tmp_path / "f.mcap"
    before = time.time_ns()
    with FlightLogWriter(path) as w:
        w.meta(mission="wind_turbine", start_time_ns=before)
        w.plan(plan)
        _fill(w, 20)
    after = time.time_ns()
    with open(path, "rb") as f:
        stamps = [(ch.topic, m.log_time, m.publish_time)
                  for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    plan_topics = {t for t, _l, _p in stamps if t.startswith("/stlfleet/")}
    assert {"/stlfleet/mission", "/stlfleet/plan", "/stlfleet/scene"} <= plan_topics
    assert all(before <= lt <= after and before <= pt <= after for _t, lt, pt in stamps)
    # and the plan still reads back from the log
    assert read_flight_log(path).plan.trajectories.keys() == plan.trajectories.keys()


def test_setpoint_rows_carry_the_yaw_rate_and_ten_value_logs_still_read(tmp_path: Path) -> None:
    """Setpoints are logged as sent: 11 NED values (x y z vx vy vz ax ay az ψ ψ̇) and the ENU
    yaw rate; a log written before the yaw rate was sent (10 NED values, no yaw_rate) reads
    with its own width."""
    new, old = tmp_path / "new.mcap", tmp_path / "old.mcap"
    with FlightLogWriter(new) as w:
        w.event("mission_start", "go", t_mission=0.0, clock_offset=0.0)
        for i in range(20):
            enu = np.array([0.1 * i, 1, 2, 0.5, 0, 0, 0, 0, 0, 0.3, 0.25])  # ψ̇ ENU 0.25
            ned = np.array([1, 0.1 * i, -2, 0, 0.5, 0, 0, 0.4, 0, 1.27, -0.25])  # ψ̇ NED
            w.setpoint("uav1", i, 0.05 * i, "mission", enu, ned)
    with FlightLogWriter(old) as w:
        w.event("mission_start", "go", t_mission=0.0, clock_offset=0.0)
        for i in range(20):  # the round-2 record: no yaw_rate key, ten NED values
            w.write_json("/vehicles/uav1/setpoint", "stlfleet.Setpoint", {
                "tick": i, "t": 0.05 * i, "phase": "mission", "p": [0.1 * i, 1, 2],
                "v": [0.5, 0, 0], "a": [0, 0, 0], "yaw": 0.3,
                "ned": [1, 0.1 * i, -2, 0, 0.5, 0, 0, 0.4, 0, 1.27]})
    v = read_flight_log(new).vehicles["uav1"]
    assert v.setpoint_ned.shape == (20, 11)
    assert np.allclose(v.setpoint_ned[:, 10], -0.25) and np.allclose(v.setpoint_yaw_rate, 0.25)
    assert np.allclose(v.setpoint_ned[:, 1], 0.1 * np.arange(20))
    o = read_flight_log(old).vehicles["uav1"]
    assert o.setpoint_ned.shape == (20, 10)
    assert np.allclose(o.setpoint_ned[:, 7], 0.4) and np.all(np.isnan(o.setpoint_yaw_rate))
    assert np.allclose(o.setpoint_p[:, 0], v.setpoint_p[:, 0])


def test_setpoint_rows_of_mixed_width_are_padded() -> None:
    from executor.log.flightlog import _rows

    rows = _rows([[1.0] * 10, [2.0] * 11, None, [3.0, None] + [0.0] * 9], 10)
    assert rows.shape == (4, 11)
    assert np.isnan(rows[0, 10]) and rows[1, 10] == 2.0 and np.all(np.isnan(rows[2]))
    assert rows[3, 0] == 3.0 and np.isnan(rows[3, 1])
    assert _rows([], 10).shape == (0, 10)


def test_drag_records_read_in_mission_time(tmp_path: Path) -> None:
    """``/vehicles/<id>/drag`` ({t, k, lag, samples} at 1 Hz, t on the executor clock) reads
    as arrays in mission time; a lag logged as null (no recent motion) is nan."""
    from executor.log.flightlog import drag_payload
    from vehicles.drag import DragEstimate

    path = tmp_path / "f.mcap"
    with FlightLogWriter(path) as w:
        w.event("mission_start", "go", t_mission=10.0, clock_offset=10.0)
        for i, (k, lag) in enumerate([(1.0, float("nan")), (1.0, float("nan")),
                                      (1.05, 0.2), (1.1, 0.1)]):
            w.write_json("/vehicles/uav2/drag", "stlfleet.DragEstimate",
                         drag_payload(9.0 + i, DragEstimate(k, lag, 10 * i)))
    log = read_flight_log(path)
    v = log.vehicles["uav2"]
    assert np.allclose(v.drag_t, [-1.0, 0.0, 1.0, 2.0])
    assert np.allclose(v.drag_k, [1.0, 1.0, 1.05, 1.1])
    assert np.isnan(v.drag_lag[:2]).all() and np.allclose(v.drag_lag[2:], [0.2, 0.1])
    assert v.drag_samples.tolist() == [0, 10, 20, 30]
    assert log.vehicles["uav2"].setpoint_ned.shape == (0, 10)  # no setpoints: empty, 10 wide
