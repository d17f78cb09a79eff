"""The faults file's pydantic schema: one exact line per kind of bad field, and what it accepts."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_mock.faults import FOREVER, FaultError, FaultSchedule

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("doc, line", [
    # a number of the wrong type (a string, a boolean, NaN)
    ("- {at: 1, kind: gust, bearing_deg: 90, magnitude: lots, duration: 1}",
     "events[0].magnitude: must be a finite number, not 'lots'"),
    ("- {at: true, kind: crash}", "events[0].at: must be a finite number, not True"),
    ("- {at: .nan, kind: crash}", "events[0].at: must be a finite number, not nan"),
    # below / above its range
    ("- {at: 0, kind: crash}\n- {at: 1, kind: gust, bearing_deg: 9, magnitude: -3, duration: 1}",
     "events[1].magnitude: must be >= 0, not -3"),
    ("- {at: 1, kind: packet_loss, percent: 300}", "events[0].percent: must be <= 100, not 300"),
    ("- {at: 1, kind: shove, ned: [1, 0, 0], duration: 0}",
     "events[0].duration: must be >= 0.001, not 0"),
    # required, with the unit or alternative where there is one
    ("- {at: 1, kind: link_cut}", "events[0].duration: required (seconds or 'forever')"),
    ("- {kind: crash}", "events[0].at: required (s since arming or boot)"),
    ("- {at: 1, kind: wind}", "events[0].speed: required (or ned / enu)"),
    ("- {at: 1, kind: wind, speed: 3}", "events[0].bearing_deg: required"),
    ("- {at: 1, kind: push}", "events[0].ned: required (or enu)"),
    # one of a set
    ("- {at: 1, kind: packet_loss, percent: 5, direction: sideways}",
     "events[0].direction: must be 'up', 'down' or 'both', not 'sideways'"),
    ("{clock: later, events: []}", "clock: must be 'arming' or 'boot', not 'later'"),
    ("clock: boot\nevents:\n  - {at: 1, kind: crash, clock: null}",
     "events[0].clock: must be 'arming' or 'boot', not None"),
    ("- {at: 1, kind: hail}", "events[0].kind: must be one of wind, gust, push, shove, "
     "packet_loss, latency, link_cut, crash, battery, estimator_fail, home_shift, not 'hail'"),
    ("- {at: 1}", "events[0].kind: required, one of wind, gust, push, shove, packet_loss, "
     "latency, link_cut, crash, battery, estimator_fail, home_shift"),
    # a vector
    ("- {at: 1, kind: push, ned: [1, 2]}", "events[0].ned: must be a list of 3 numbers"),
    ("- {at: 1, kind: push, enu: [1, x, 2]}", "events[0].enu: must be a list of 3 numbers"),
    ("- {at: 1, kind: push, ned: null}", "events[0].ned: must be a list of 3 numbers"),
    ("- {at: 1, kind: push, ned: [1, 0, 0], enu: [0, 1, 0]}",
     "events[0]: give either ned or enu, not both"),
    # unknown keys (before anything else wrong in the same event), in an event or the file
    ("- {at: -1, kind: crash, colour: red}", "events[0].colour: unknown key"),
    ("{clock: boot, event: []}", "event: unknown key"),
    # the shape of the file and of an event
    ("just text", "events: must be a list of events"),
    ("events: {at: 1}", "events: must be a list of events"),
    ("- 3", "events[0]: must be a mapping with 'at' and 'kind'"),
])
def test_bad_field_is_one_exact_line(tmp_path: Path, doc: str, line: str) -> None:
    path = tmp_path / "gust.yaml"
    path.write_text(doc + "\n")
    with pytest.raises(FaultError) as exc:
        FaultSchedule.load(path)
    assert str(exc.value) == f"{path}: {line}"


def test_the_first_bad_event_is_named() -> None:
    doc = [{"at": 1, "kind": "crash"}, {"at": 2, "kind": "battery"},
           {"at": -1, "kind": "meteor"}]
    with pytest.raises(FaultError, match=r"^f\.yaml: events\[1\]\.percent: required"):
        FaultSchedule.from_document(doc, "f.yaml")


def test_every_scenario_faults_file_loads() -> None:
    files = sorted((ROOT / "scenarios" / "faults").glob("*.yaml"))
    assert files
    kinds = {e.kind for f in files for e in FaultSchedule.load(f).events}
    assert {"gust", "link_cut", "packet_loss", "estimator_fail"} <= kinds


def test_accepted_forms_keep_their_meaning() -> None:
    sched = FaultSchedule.from_document({"clock": "boot", "events": [
        {"at": 0, "kind": "wind", "enu": [3, 1, 0.5], "speed": "ignored", "bearing_deg": None},
        {"at": 1, "kind": "wind", "speed": 2, "bearing_deg": 90, "duration": "inf"},
        {"at": 2, "kind": "link_cut", "duration": None, "clock": "arming"},
        {"at": 3, "kind": "gust", "bearing_deg": 0, "magnitude": 1, "duration": 1,
         "percent": "a key of another kind: ignored"},
        {"at": 4, "kind": "latency", "ms": 150},
        {"at": 5, "kind": "shove", "ned": [1, 2, 3], "duration": 60},
        {"at": 6, "kind": "home_shift", "up": -2},
    ]}, "f.yaml")
    wind_enu, wind_speed, cut, gust, latency, shove, home = sched.events
    assert home.magnitude == -2.0 and isinstance(home.magnitude, float)
    assert wind_enu.vector_ned == (1.0, 3.0, -0.5) and wind_enu.clock == "boot"
    assert wind_speed.vector_ned == pytest.approx((0.0, 2.0, 0.0), abs=1e-12)
    assert wind_speed.duration == FOREVER and cut.duration == FOREVER
    assert cut.clock == "arming" and gust.percent == 0.0 and gust.clock == "boot"
    assert latency.latency_ms == 150.0 and math.isinf(latency.duration)
    assert shove.vector_ned == (1.0, 2.0, 3.0) and shove.duration == 60.0
    assert all(isinstance(c, float) for e in sched.events for c in e.vector_ned)
    assert FaultSchedule.from_document(None).events == []
    assert FaultSchedule.from_document({"events": None}).events == []


def test_a_mock_without_faults_does_not_load_pydantic() -> None:
    """The schema is loaded only to read a file: a mock's start-up does not pay for it."""
    code = ("import sys, sitl_mock.cli, sitl_mock.runner, sitl_mock.autopilot; "
            "print('pydantic' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
