"""scenarios/faults/gust.yaml, the README's "try a fault by hand" (``executor dry-run plan.mcap
--speedup 2 --faults uav3=scenarios/faults/gust.yaml``), stays placed for the plan of the
built-in scenario: one gust on uav3's arming clock, in the middle of its flight between two of
its tasks and along its path, where ``executor demo`` places its own (its replan and the
SATISFIED verdict were checked by running that command; the demo's tests fly the same
placement)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from executor.cli.commands.demo import ARMING_TO_MISSION, GUST_DURATION, gust_time
from planning.plan_io import read_plan
from sitl_mock.faults import FaultSchedule

ROOT = Path(__file__).resolve().parents[2]


def test_the_readme_gust_is_placed_for_the_built_in_plan(tmp_path):
    out = tmp_path / "plan.mcap"
    subprocess.run([sys.executable, "-m", "executor", "plan",
                    str(ROOT / "scenarios" / "wind_turbine.yaml"), "-o", str(out)],
                   check=True, capture_output=True, timeout=600)
    plan = read_plan(out)
    placed = gust_time(plan, "uav3")
    assert placed is not None
    t, bearing = placed
    (ev,) = FaultSchedule.load(ROOT / "scenarios" / "faults" / "gust.yaml").events
    assert ev.kind == "gust" and ev.clock == "arming"
    assert ev.at == pytest.approx(ARMING_TO_MISSION + t, abs=0.5)
    assert abs((ev.bearing_deg - bearing + 180.0) % 360.0 - 180.0) < 15.0
    assert ev.duration == GUST_DURATION
    # between two of uav3's tasks, not during one (gust and its 1.5 s inside the gap)
    visits = sorted(plan.assignment["uav3"], key=lambda v: v.start)
    t_gust = ev.at - ARMING_TO_MISSION
    assert any(a.end < t_gust and t_gust + ev.duration < b.start
               for a, b in zip(visits, visits[1:], strict=False))
    # a push > η = 1 m on the PX4 SIH-like airframe (drag 1 /s), not the 22 m/s of the
    # earlier 0.3 /s airframe that carried uav3 8 m
    assert 7.0 <= ev.magnitude <= 10.0
