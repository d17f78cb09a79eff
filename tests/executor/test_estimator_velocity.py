"""The velocity check compares the estimator's velocity with the GNSS receiver's (GPS_RAW_INT),
each GNSS sample on the vehicle's boot clock where it carries one, and names a failing spec of a
vehicle whose estimate was off as following it; the reader keeps the rows it needs."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.writer import Writer

from executor.analysis.estimator import (
    VELOCITY_OFF_MS,
    EstimatorReport,
    VelocityCheck,
    causes,
    grouped,
    velocity_of,
)
from executor.log.reader import read_flight_log

BOOT0 = 50.0  # s: the vehicle's boot clock at mission time 0


def _vehicle(bias_north: float, *, gnss_late: float = 0.0) -> SimpleNamespace:
    """Accelerating east at 1 m/s² then braking (ENU velocity at 20 Hz); the estimate is the
    truth plus ``bias_north``; GNSS at 5 Hz, stamped on the boot clock, received
    ``gnss_late`` s after its sample."""
    t = np.arange(0.0, 13.0, 0.05)
    east = np.where(t < 6.5, t, 13.0 - t) * 0.2
    vel = np.column_stack([east, np.full_like(t, bias_north), np.zeros_like(t)])
    sample = np.arange(0.0, 13.0, 0.2)
    true_east = np.where(sample < 6.5, sample, 13.0 - sample) * 0.2
    gnss = np.column_stack([sample + gnss_late, sample + BOOT0, np.zeros_like(sample), true_east])
    return SimpleNamespace(t=t, velocity=vel, gnss=gnss)


CLOCK = SimpleNamespace(line=(0.0, -BOOT0))  # mission = boot − BOOT0


def test_an_estimate_biased_north_is_off_by_the_bias() -> None:
    check = velocity_of("uav3", _vehicle(0.4), CLOCK, 0.0, 13.0)
    assert check is not None and check.samples == 65
    assert check.error_median == pytest.approx(0.4, abs=1e-6)
    assert check.error_max == pytest.approx(0.4, abs=1e-6)


def test_a_late_gnss_sample_is_judged_at_its_boot_time() -> None:
    """Received 0.5 s late, stamped right: no error on the boot clock; judged by arrival the
    accelerating vehicle would look 0.1 m/s off."""
    late = _vehicle(0.0, gnss_late=0.5)
    on_boot = velocity_of("uav1", late, CLOCK, 0.0, 13.0)
    assert on_boot is not None and on_boot.error_max == pytest.approx(0.0, abs=1e-6)
    by_arrival = velocity_of("uav1", late, None, 0.0, 13.0)
    assert by_arrival is not None and by_arrival.error_median == pytest.approx(0.1, abs=0.01)
    # a UNIX time stamp (ArduPilot) is not a boot time: arrival it is
    epoch = _vehicle(0.0, gnss_late=0.5)
    epoch.gnss[:, 1] += 1.7e9
    assert velocity_of("uav1", epoch, CLOCK, 0.0, 13.0).error_median == pytest.approx(
        0.1, abs=0.01)


def test_too_few_gnss_samples_say_nothing() -> None:
    v = _vehicle(0.4)
    v.gnss = v.gnss[:4]
    assert velocity_of("uav1", v, CLOCK, 0.0, 13.0) is None
    assert velocity_of("uav1", SimpleNamespace(t=v.t, velocity=v.velocity), CLOCK, 0.0,
                       13.0) is None


def _analysis() -> SimpleNamespace:
    spec = lambda name, vehicle, worst, ok: SimpleNamespace(  # noqa: E731
        name=name, vehicle=vehicle, worst_time=worst, satisfied=ok)
    return SimpleNamespace(
        safety=SimpleNamespace(tracking=[]), replans=[],
        specs=[spec("hm.uav3", "uav3", 12.9, False), spec("hm.uav1", "uav1", 12.9, False),
               spec("dis.uav2.uav3", None, 4.0, False), spec("tr.T3", "uav3", 9.0, True)])


def _check(vid: str, off_until: float, off: float) -> VelocityCheck:
    """e_v: ``off`` m/s until ``off_until``, 0.05 after it (5 Hz over 13 s)."""
    when = np.arange(0.0, 13.0, 0.2)
    err = np.where(when <= off_until, off, 0.05)
    return VelocityCheck(vid, float(np.median(err)), float(err.max()), len(when), when, err)


def test_a_failing_spec_after_the_velocity_was_off_names_it() -> None:
    """uav3's estimate was off until 6 s: that explains its pair spec failing at 4 s, not its
    home spec at 12.9 s; uav1's estimate was never off."""
    report = EstimatorReport(velocities=[_check("uav3", 6.0, 0.66),
                                         _check("uav1", 13.0, VELOCITY_OFF_MS / 2)])
    found = causes(_analysis(), report)
    assert [(c.vehicle_id, c.what) for c in found] == [("uav3", "dis.uav2.uav3")]
    (c,) = found
    assert c.cause == "estimator velocity" and c.t == 4.0 and c.cause_t == 1.0
    assert "0.66 m/s (median) in the 3 s before t = 4.00 s" in c.text
    late = EstimatorReport(velocities=[_check("uav3", 13.0, 0.66)])
    groups = grouped(causes(_analysis(), late))  # one per window, in time order
    assert [(g[0].cause_t, g[1]) for g in groups] == [(1.0, ["dis.uav2.uav3"]),
                                                      (pytest.approx(9.9), ["hm.uav3"])]
    assert json.dumps(late.to_json())  # the samples stay out of the JSON


def test_the_reader_keeps_the_gnss_velocity(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="test", library="test")
        schema = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        ch = {}
        for topic in ("/flight/meta", "/flight/events", "/vehicles/uav1/mavlink/GPS_RAW_INT"):
            ch[topic] = w.register_channel(topic=topic, message_encoding="json",
                                           schema_id=schema)

        def put(topic: str, payload: dict, ns: int) -> None:
            w.add_message(channel_id=ch[topic], log_time=ns, publish_time=ns,
                          data=json.dumps(payload).encode())

        put("/flight/meta", {"version": 1}, 0)
        put("/flight/events", {"t": 100.0, "kind": "mission_start", "level": "info",
                               "vehicle": None, "text": "start", "clock_offset": 100.0}, 1)
        rows = [(3, 100, 9000), (3, 200, 0), (2, 100, 0), (3, 65535, 0), (3, 100, 65535)]
        for i, (fix, vel, cog) in enumerate(rows):
            put("/vehicles/uav1/mavlink/GPS_RAW_INT",
                {"t": 100.0 + 0.2 * i, "time_usec": 7_000_000 + 200_000 * i, "fix_type": fix,
                 "vel": vel, "cog": cog}, 10 + i)
        w.finish()
    g = read_flight_log(path).vehicles["uav1"].gnss
    # no fix, unknown speed, unknown course: left out
    assert g.shape == (2, 4)
    assert np.allclose(g[:, :2], [[0.0, 7.0], [0.2, 7.2]])
    assert np.allclose(g[:, 2:], [[0.0, 1.0], [2.0, 0.0]], atol=1e-9)  # east at 1, north at 2
