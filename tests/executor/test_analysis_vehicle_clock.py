"""The analysis judges heading on the vehicle's own clock (ATTITUDE time_boot_ms) when the log has
it, names estimator heading resets (ODOMETRY reset_counter) and ground contacts seen by the
rangefinder (DISTANCE_SENSOR) as the causes of the figures that follow them, and the reader
keeps the raw MAVLink those need."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.writer import Writer

from executor.analysis.estimator import (
    EstimatorReport,
    causes,
    grouped,
    heights_of,
    resets_of,
)
from executor.analysis.metrics import Tracking
from executor.analysis.vehicle_clock import (
    heading_error,
    receive_delays,
    retime_headings,
    vehicle_heading,
)
from executor.log.reader import read_flight_log

RATE = 0.6  # rad/s, a steady turn (ENU)


def _turning_vehicle(late: bool, *, step_at: float | None = None, step: float = 0.0,
                     reset_at: float | None = None) -> SimpleNamespace:
    """A vehicle turning at RATE that flew its reference exactly; its ATTITUDE arrives 5 ms
    late, except (``late``) a burst 4–5 s received 0.4 s late. ``step``: a heading jump (rad)
    at boot time ``step_at`` that the yaw rate does not explain; ``reset_at``: ODOMETRY's
    reset_counter steps there."""
    boot = np.arange(0.0, 10.0, 0.05)
    psi = RATE * boot + (step if step_at is not None else 0.0) * (boot >= (step_at or 0))
    delay = np.full_like(boot, 0.005)
    if late:
        delay[(boot >= 4.0) & (boot < 5.0)] = 0.4
    recv = boot + delay  # mission time: the boot time, plus the delay
    ned = math.pi / 2 - psi
    attitude = np.column_stack([recv, boot + 50.0, ned, np.full_like(boot, -RATE)])
    # the state samples: the last ATTITUDE received, at 20 Hz of the executor's clock
    t = np.arange(0.0, 10.0, 0.05)
    k = np.clip(np.searchsorted(recv, t, side="right") - 1, 0, len(recv) - 1)
    odo_boot = np.arange(0.0, 10.0, 0.033)
    counter = np.where(odo_boot >= (reset_at if reset_at is not None else 1e9), 17, 16)
    odometry = np.column_stack([odo_boot + 0.005, odo_boot + 50.0, counter])
    return SimpleNamespace(t=t, yaw=psi[k], position=np.column_stack(
        [t, 0 * t, np.full_like(t, 0.9)]), attitude=attitude, odometry=odometry,
        rangefinder=np.zeros((0, 3)))


def test_receive_delays_are_above_a_drifting_clock_line() -> None:
    boot = np.arange(0.0, 20.0, 0.05)
    delay = 0.01 + 0.3 * (np.sin(boot) > 0.9)
    recv = boot * 1.007 + 3.0 + delay  # the SITL clock runs 0.7 % off
    d = receive_delays(recv, boot)
    assert np.all(d >= -1e-9)
    assert np.max(np.abs(d - (delay - delay.min()))) < 0.01


def test_heading_on_the_vehicle_clock_removes_a_late_burst() -> None:
    v = _turning_vehicle(late=True)
    vh = vehicle_heading(v)
    assert vh is not None
    ref_t = np.arange(0.0, 10.0, 0.05)
    e = heading_error(vh, ref_t, RATE * ref_t, 0.0, 10.0)
    assert e is not None and e.max_deg < 0.5 and e.delay_max == pytest.approx(0.395, abs=0.01)
    # by arrival the same flight reads ~0.4 s · 0.6 rad/s = 14° behind in the burst
    arrival = np.degrees(np.abs(v.yaw - RATE * v.t))
    assert arrival.max() > 10.0


def test_tracking_rows_say_whose_clock_timed_the_heading() -> None:
    v = _turning_vehicle(late=True)
    heads = {"uav1": vehicle_heading(v)}
    ref = SimpleNamespace(t=np.arange(0.0, 10.0, 0.05), yaw=RATE * np.arange(0.0, 10.0, 0.05))
    rows = [Tracking("uav1", 0.1, 0.2, 1.0, heading_median_deg=3.0, heading_max_deg=14.0,
                     heading_time_of_max=4.5),
            Tracking("uav2", 0.1, 0.2, 1.0, heading_median_deg=1.0, heading_max_deg=2.0)]
    retime_headings(rows, {"uav1": ref, "uav2": ref}, heads, 10.0)
    assert rows[0].heading_clock == "vehicle" and rows[0].heading_max_deg < 0.5
    assert rows[0].heading_arrival_max_deg == 14.0 and rows[0].heading_arrival_median_deg == 3.0
    assert rows[1].heading_clock == "arrival" and rows[1].heading_max_deg == 2.0  # no ATTITUDE


def test_a_reset_counter_step_is_a_reset_with_its_heading_jump() -> None:
    v = _turning_vehicle(late=False, step_at=3.0, step=math.radians(-8.0), reset_at=3.0)
    vh = vehicle_heading(v)
    resets = resets_of("uav1", v, vh, 0.0, 10.0)
    assert len(resets) == 1
    r = resets[0]
    assert r.t == pytest.approx(3.0, abs=0.05) and r.counter == 17
    assert r.heading_jump_deg == pytest.approx(-8.0, abs=0.5)
    # a turn the yaw rate explains is no jump
    quiet = _turning_vehicle(late=False, reset_at=3.0)
    (q,) = resets_of("uav1", quiet, vehicle_heading(quiet), 0.0, 10.0)
    assert abs(q.heading_jump_deg) < 0.5
    assert resets_of("uav1", quiet, vehicle_heading(quiet), 5.0, 10.0) == []


def test_ground_contact_and_height_error_from_the_rangefinder() -> None:
    v = _turning_vehicle(late=False)
    boot = np.arange(0.0, 10.0, 0.1)
    dist = np.where((boot >= 6.0) & (boot < 8.0), 0.0, 0.9 - 0.05 * boot)
    v.rangefinder = np.column_stack([boot + 0.005, boot + 50.0, dist])
    check, contacts = heights_of("uav1", v, vehicle_heading(v), 0.0, 10.0)
    assert check is not None and check.error_max == pytest.approx(0.9, abs=0.01)
    assert check.error_min == pytest.approx(0.0, abs=0.01)
    assert len(contacts) == 1
    c = contacts[0]
    assert c.start == pytest.approx(6.0, abs=0.06) and c.end == pytest.approx(7.9, abs=0.06)
    assert c.estimate_height == pytest.approx(0.9) and c.range_min == 0.0


def _analysis(heading_t: float) -> SimpleNamespace:
    tr = Tracking("uav2", 0.5, 2.0, 12.0, heading_max_deg=30.0, heading_time_of_max=heading_t)
    other = Tracking("uav1", 0.2, 0.4, 3.0, heading_max_deg=9.0, heading_time_of_max=1.6)
    specs = [SimpleNamespace(name="hm.uav2", vehicle="uav2", satisfied=False),
             SimpleNamespace(name="dis.uav1.uav2", vehicle=None, satisfied=False),
             SimpleNamespace(name="hm.uav3", vehicle="uav3", satisfied=False),
             SimpleNamespace(name="hm.uav1", vehicle="uav1", satisfied=True)]
    replans = [SimpleNamespace(t=10.9, vehicle="uav2"), SimpleNamespace(t=2.0, vehicle="uav2"),
               SimpleNamespace(t=11.0, vehicle="uav3")]
    return SimpleNamespace(safety=SimpleNamespace(tracking=[tr, other]), specs=specs,
                           replans=replans)


def test_causes_name_the_reset_and_the_contact() -> None:
    from executor.analysis.estimator import EstimatorReset, GroundContact

    report = EstimatorReport(
        resets=[EstimatorReset("uav1", 1.0, 4.1, 17), EstimatorReset("uav2", 1.2, -0.5, 17)],
        contacts=[GroundContact("uav2", 9.9, 13.0, 0.81, 0.0)])
    found = causes(_analysis(12.6), report)
    kinds = {(c.vehicle_id, c.cause, c.what) for c in found}
    assert ("uav1", "estimator heading reset", "heading max 9.0° at 1.60 s") in kinds
    assert ("uav2", "ground contact", "hm.uav2") in kinds
    assert ("uav2", "ground contact", "dis.uav1.uav2") in kinds
    assert ("uav2", "ground contact", "replan at 10.90 s") in kinds
    assert ("uav2", "ground contact", "heading max 30.0° at 12.60 s") in kinds
    # not: a satisfied spec, another vehicle's spec, a replan before the contact, a reset
    # too small to explain a heading figure
    assert not any(c.what in ("hm.uav1", "hm.uav3", "replan at 2.00 s") for c in found)
    assert not any(c.vehicle_id == "uav2" and c.cause == "estimator heading reset"
                   for c in found)
    groups = grouped(found)
    assert [(g[0].vehicle_id, g[0].cause) for g in groups] == [
        ("uav1", "estimator heading reset"), ("uav2", "ground contact")]
    # a heading max long after the contact is not explained by it
    late = causes(_analysis(20.0), report)
    assert not any(c.what.startswith("heading max 30.0") for c in late)


def _write_log(path: Path) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="test", library="test")
        schema = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        channels: dict[str, int] = {}

        def put(topic: str, payload: dict, ns: int) -> None:
            if topic not in channels:
                channels[topic] = w.register_channel(topic=topic, message_encoding="json",
                                                     schema_id=schema)
            w.add_message(channel_id=channels[topic], log_time=ns, publish_time=ns,
                          data=json.dumps(payload).encode())

        put("/flight/meta", {"version": 1}, 0)
        put("/flight/events", {"t": 100.0, "kind": "mission_start", "level": "info",
                               "vehicle": None, "text": "start", "clock_offset": 100.0}, 1)
        base = "/vehicles/uav1/mavlink/"
        for i in range(5):
            t = 100.0 + 0.05 * i
            put(base + "ATTITUDE", {"t": t, "time_boot_ms": 7000 + 50 * i, "yaw": 0.1 * i,
                                    "yawspeed": 0.2}, 10 + i)
            put(base + "ODOMETRY", {"t": t, "time_usec": 7_000_000 + 50_000 * i,
                                    "reset_counter": 16 + (i >= 3)}, 20 + i)
            put(base + "DISTANCE_SENSOR", {"t": t, "time_boot_ms": 7000 + 50 * i,
                                           "current_distance": 65529 if i == 0 else 80 + i,
                                           "max_distance": 10000}, 30 + i)
            put(base + "HIGHRES_IMU", {"t": t}, 40 + i)
        w.finish()


def test_the_reader_keeps_attitude_odometry_and_range(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _write_log(path)
    v = read_flight_log(path).vehicles["uav1"]
    assert v.attitude.shape == (5, 4)
    assert np.allclose(v.attitude[:, 0], 0.05 * np.arange(5))  # mission time
    assert np.allclose(v.attitude[:, 1], 7.0 + 0.05 * np.arange(5))
    assert np.allclose(v.attitude[:, 2:], np.column_stack([0.1 * np.arange(5), [0.2] * 5]))
    assert np.array_equal(v.odometry[:, 2], [16, 16, 16, 17, 17])
    assert v.rangefinder.shape == (4, 3)  # the out-of-range reading is left out
    assert np.allclose(v.rangefinder[:, 2], [0.81, 0.82, 0.83, 0.84])
    assert v.telemetry_counts["HIGHRES_IMU"] == 5


def test_an_announced_yaw_alignment_is_a_reset_too() -> None:
    """ArduPilot's EKF3 sends no ODOMETRY; it says so in a STATUSTEXT."""
    from executor.analysis.estimator import estimator_report

    v = _turning_vehicle(late=False, step_at=4.0, step=math.radians(6.0))
    v.odometry = np.zeros((0, 3))
    text = "uav1: EKF3 IMU0 MAG0 in-flight yaw alignment complete"
    log = SimpleNamespace(vehicles={"uav1": v}, events=[
        SimpleNamespace(kind="statustext", vehicle="uav1", t=4.1, text=text),
        SimpleNamespace(kind="statustext", vehicle="uav1", t=5.0, text="uav1: EKF3 lane switch")])
    report = estimator_report(log, {"uav1": vehicle_heading(v)}, 0.0, 10.0)
    (r,) = report.resets
    assert r.t == 4.1 and r.counter == -1 and "in-flight yaw alignment" in r.source
    assert r.heading_jump_deg == pytest.approx(6.0, abs=0.5)


def test_position_error_on_the_vehicle_clock_removes_a_late_burst() -> None:
    """A vehicle flying its reference at 1 m/s exactly, the states of a 0.4 s burst received
    late: by arrival they read 0.4 m off, on the vehicle's clock ~0."""
    from executor.analysis.vehicle_clock import retime_tracking

    v = _turning_vehicle(late=True)
    recv = v.attitude[:, 0]
    t = recv.copy()  # one state per ATTITUDE, received with it
    boot = v.attitude[:, 1] - 50.0
    v.t, v.position = t, np.column_stack([boot, 0 * boot, np.full_like(boot, 0.9)])
    ref = SimpleNamespace(t=np.arange(0.0, 10.0, 0.05),
                          p=np.column_stack([np.arange(0.0, 10.0, 0.05), np.zeros(200),
                                             np.full(200, 0.9)]))
    arrival = np.abs(v.position[:, 0] - np.interp(t, ref.t, ref.p[:, 0]))
    assert arrival.max() > 0.35
    row = Tracking("uav1", float(np.sqrt(np.mean(arrival ** 2))), float(arrival.max()), 4.5,
                   median=float(np.median(arrival)))
    retime_tracking([row], {"uav1": ref}, {"uav1": v}, {"uav1": vehicle_heading(v)}, 10.0)
    assert row.tracking_clock == "vehicle" and row.maximum < 0.02
    assert row.arrival_maximum == pytest.approx(arrival.max())
