"""The fence ceiling stays at the workspace top while PX4 moves its home in flight.

Real PX4 SIH, 10 flights: its commander re-set home altitude 32–59 times per flight, 2.5–3.7 m
in all (``HomePosition::update``, GNSS against baro, for 120 s after takeoff); its altitude
fence is ``alt − home.alt < GF_MAX_VER_DIST``, so with the parameter set once at preflight
uav1 at 3.4 m broke a 4.8 m ceiling. The mock's fault ``home_shift`` moves its home the same
way. Here uav1's home goes down 1.5 m four times (6 m in all) while it hovers ~1 m up: with the
parameter left at the preflight 6 m the fourth step puts it 7 m above home, through the
ceiling; the executor sets the ceiling again after each step instead.
"""

from __future__ import annotations

import pytest
import yaml
from fly_support import fly_watched, mission_on_ports, out_and_back_plan, taskless
from ports import free_block

from executor.monitor.monitor import MonitorOptions

pytestmark = pytest.mark.slow
SPEEDUP = 5.0
STEP = 1.5
STEPS_AT = (4.0, 6.0, 8.0, 10.0)  # s since arming: in the air (the mission starts at ~7.2 s)


def test_the_ceiling_follows_a_home_px4_moves_in_flight(tmp_path) -> None:
    base = free_block(70)
    plan = out_and_back_plan(taskless(mission_on_ports(base, "px4")))
    faults = tmp_path / "home.yaml"
    faults.write_text(yaml.safe_dump({"events": [
        {"at": at, "kind": "home_shift", "up": -STEP} for at in STEPS_AT]}))
    result, flight, log, _monitor, states = fly_watched(
        plan, SPEEDUP, tmp_path, base + 50, extra={"uav1": ["--faults", str(faults)]},
        monitor_options=MonitorOptions(prebuild=False, lost_timeout=5.0, replan=False))
    assert result.ok, result
    (fence,) = log.events_of("fence", "uav1")
    top = fence.fields["max_altitude"]
    kept = log.events_of("fence_ceiling", "uav1")
    assert [e.fields["parameter"] for e in kept] == ["GF_MAX_VER_DIST"] * len(STEPS_AT), \
        [e.text for e in kept]
    for i, e in enumerate(kept, 1):  # each step: the ceiling raised by what home went down
        assert e.fields["value"] == pytest.approx(top + i * STEP, abs=0.05), e.text
        assert e.fields["top_amsl"] == pytest.approx(kept[0].fields["top_amsl"], abs=1e-6)
    # never breached: uav1 flew its plan under offboard control to the end
    assert not result.lost and not log.events_of("recover")
    assert not any("geofence" in e.text.lower() for e in log.events_of("statustext", "uav1"))
    # the others' homes did not move: their ceilings were never set again
    assert not [e for e in log.events_of("fence_ceiling") if e.vehicle != "uav1"]
    # and the parameter was put back once uav1 was disarmed
    restored = [e for e in log.events_of("fence_restored", "uav1") if "restored" in e.fields]
    assert restored and "GF_MAX_VER_DIST" in restored[-1].fields["restored"], \
        [e.text for e in log.events_of("fence_restored", "uav1")]
    for s in states.values():  # every mock, asked after the flight: disarmed on the ground
        assert s.safe, s.describe()
