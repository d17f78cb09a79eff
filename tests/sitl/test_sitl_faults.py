"""Faults: YAML and CLI parsing, wind and gust model, link conditions."""

from __future__ import annotations

import argparse
import math

import pytest

from sitl_mock.cli import build_parser
from sitl_mock.faults import (
    FOREVER,
    FaultError,
    FaultEvent,
    FaultSchedule,
    LinkConditions,
    WindModel,
    events_from_cli,
)

DOC = """
clock: arming
events:
  - {at: 0, kind: wind, enu: [3, 1, 0.5], turbulence: 0.4, clock: boot}
  - {at: 5, kind: gust, bearing_deg: 90, magnitude: 6, duration: 2}
  - {at: 6, kind: push, ned: [1, 0, 0]}
  - {at: 7, kind: packet_loss, percent: 30, direction: up, duration: 10}
  - {at: 8, kind: latency, ms: 150}
  - {at: 9, kind: link_cut, duration: forever}
  - {at: 10, kind: crash}
  - {at: 11, kind: battery, percent: 12}
  - {at: 3, kind: wind, speed: 4, bearing_deg: 180}
"""


def test_yaml_document(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text(DOC)
    sched = FaultSchedule.load(path)
    by_kind = {e.kind: e for e in sched.events if e.kind != "wind"}
    winds = [e for e in sched.events if e.kind == "wind"]
    # ENU (e, n, u) -> NED (n, e, d)
    assert winds[0].vector_ned == (1.0, 3.0, -0.5) and winds[0].clock == "boot"
    assert winds[1].vector_ned == pytest.approx((-4.0, 0.0, 0.0), abs=1e-12)
    assert by_kind["gust"].duration == 2.0 and by_kind["gust"].clock == "arming"
    assert by_kind["packet_loss"].direction == "up" and by_kind["packet_loss"].percent == 30
    assert by_kind["latency"].duration == FOREVER
    assert by_kind["link_cut"].duration == FOREVER
    # boot events come due without arming, arming events only after
    assert [e.kind for e in sched.pop_due(100.0, None)] == ["wind"]
    assert [e.kind for e in sched.pop_due(100.0, 5.5)] == ["wind", "gust"]
    assert sched.pop_due(100.0, 5.9) == []


@pytest.mark.parametrize("doc, field", [
    ("- {at: 1, kind: hail}", "events[0].kind"),
    ("- {at: -1, kind: crash}", "events[0].at"),
    ("- {kind: crash}", "events[0].at"),
    ("- {at: 1, kind: packet_loss, percent: 130}", "events[0].percent"),
    ("- {at: 1, kind: packet_loss, percent: 10, direction: sideways}", "events[0].direction"),
    ("- {at: 1, kind: push}", "events[0].ned"),
    ("- {at: 1, kind: push, ned: [1, 2]}", "events[0].ned"),
    ("- {at: 1, kind: link_cut}", "events[0].duration"),
    ("- {at: 1, kind: crash, colour: red}", "events[0].colour"),
    ("{clock: later, events: []}", "clock"),
    ("just text", "events"),
])
def test_bad_yaml_names_file_and_field(tmp_path, doc, field):
    path = tmp_path / "bad.yaml"
    path.write_text(doc)
    with pytest.raises(FaultError) as exc:
        FaultSchedule.load(path)
    msg = str(exc.value)
    assert msg.startswith(str(path)) and field in msg and "\n" not in msg


def test_missing_file_is_a_fault_error(tmp_path):
    with pytest.raises(FaultError, match="cannot read"):
        FaultSchedule.load(tmp_path / "nope.yaml")


def test_cli_flags_become_events():
    a = build_parser().parse_args([
        "--wind", "1,2,0", "--gust", "4,45,5,1.5", "--push", "3,0,1,0",
        "--packet-loss", "20,down", "--latency", "100,2,3", "--link-cut", "6,forever",
        "--crash-at", "30",
    ])
    evs = {e.kind: e for e in events_from_cli(a)}
    assert evs["wind"].vector_ned == (1.0, 2.0, 0.0) and evs["wind"].clock == "boot"
    assert evs["gust"].at == 4 and evs["gust"].bearing_deg == 45 and evs["gust"].magnitude == 5
    assert evs["push"].vector_ned == (0.0, 1.0, 0.0)
    assert evs["packet_loss"].direction == "down" and evs["packet_loss"].clock == "boot"
    assert evs["latency"].at == 2 and evs["latency"].duration == 3
    assert evs["link_cut"].duration == FOREVER and evs["crash"].at == 30


def test_bad_cli_fault_flag():
    with pytest.raises(FaultError, match="--gust"):
        events_from_cli(argparse.Namespace(gust=["1,2,3"]))


def test_gust_is_one_minus_cosine_with_the_given_peak_and_direction():
    w = WindModel(seed=1)
    w.add_gust(FaultEvent(0.0, "gust", bearing_deg=90.0, magnitude=6.0, duration=2.0), 10.0)
    samples = {t: w.update(10.0 + t, 0.01) for t in (0.0, 0.5, 1.0, 1.5, 2.0)}
    assert samples[1.0] == pytest.approx((0.0, 6.0, 0.0), abs=1e-9)  # peak mid-gust, east
    assert samples[0.5][1] == pytest.approx(3.0) and samples[1.5][1] == pytest.approx(3.0)
    assert samples[0.0][1] == pytest.approx(0.0, abs=1e-12)
    assert w.update(12.5, 0.01) == (0.0, 0.0, 0.0) and not w.active


def test_turbulence_is_seeded():
    def series(seed):
        w = WindModel(seed)
        w.set_steady(FaultEvent(0.0, "wind", vector_ned=(2.0, 0.0, 0.0), turbulence=1.0), 0.0)
        return [w.update(i * 0.004, 0.004) for i in range(2000)]

    a, b, c = series(3), series(3), series(4)
    assert a == b and a != c
    mean_n = sum(v[0] for v in a) / len(a)
    assert 1.0 < mean_n < 3.0 and max(abs(v[1]) for v in a) > 0.1


def test_link_conditions_expire():
    lc = LinkConditions()
    lc.apply(FaultEvent(0, "packet_loss", percent=25, direction="down", duration=2.0), 1.0)
    lc.apply(FaultEvent(0, "link_cut", duration=1.0), 1.0)
    assert lc.loss_down == 0.25 and lc.loss_up == 0.0 and lc.cut
    lc.expire(2.5)
    assert not lc.cut and lc.loss_down == 0.25
    lc.expire(3.0)
    assert lc.loss_down == 0.0
    assert math.isinf(FOREVER)
