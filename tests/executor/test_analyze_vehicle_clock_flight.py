"""``executor analyze`` on a mock flight log: heading is judged on each vehicle's own clock
(the mock's ATTITUDE carries time_boot_ms, as PX4's and ArduPilot's do), the row says so and
keeps the figures by arrival; the height estimate is checked against the mock PX4's
rangefinder (SIH's DISTANCE_SENSOR); the estimator report is in the JSON."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from ports import free_block

from executor.analysis.analysis import analyze_file
from executor.cli.main import main
from planning.plan_io import write_plan


def test_a_mock_flight_is_judged_on_the_vehicle_clock(tmp_path: Path, turbine_plan,
                                                      capsys) -> None:
    mission = turbine_plan.mission
    base = free_block(70)
    vehicles = tuple(v.model_copy(update={"url": f"udpin://127.0.0.1:{base + i}"})
                     for i, v in enumerate(mission.vehicles))
    plan = dataclasses.replace(turbine_plan,
                               mission=mission.model_copy(update={"vehicles": vehicles}))
    plan_path = write_plan(plan, tmp_path / "plan.mcap")
    log_path = tmp_path / "flight.mcap"
    rc = main(["dry-run", str(plan_path), "--speedup", "2", "--log", str(log_path),
               "--no-tui", "--no-monitor", "--mock-arg=--realism-off=wander",
               "--drag-feedforward", "1.0"])
    # what is checked is how the log is analysed, not the verdict (exit 1 = VIOLATED: a flight
    # on a starved machine may miss its home box); a flight that did not fly is exit 2 or more
    assert rc in (0, 1), rc
    a = analyze_file(log_path)
    assert {t.vehicle_id for t in a.safety.tracking} == set(mission.vehicle_ids)
    for tr in a.safety.tracking:
        assert tr.heading_clock == "vehicle" and tr.tracking_clock == "vehicle", tr
        assert tr.arrival_maximum is not None and 0.0 <= tr.median <= tr.maximum
        assert tr.heading_arrival_max_deg is not None and tr.heading_delay_max is not None
        assert 0.0 <= tr.heading_median_deg <= tr.heading_max_deg
        assert 0.0 <= tr.heading_time_of_max <= a.horizon_flown + 1e-9
    assert a.estimator is not None
    # the mock's PX4 sends SIH's rangefinder (the true height): its height estimate is checked
    # against it, and a flight that never touched the ground has no ground contact
    heights = {h.vehicle_id: h for h in a.estimator.heights}
    assert set(heights) == set(mission.vehicle_ids)
    for h in heights.values():
        assert h.samples > 50 and -0.3 < h.error_min <= h.error_max < 0.3, h
    assert a.estimator.contacts == [] and a.causes == []
    assert {v.heading_clock for v in a.vehicle_summaries()} == {"vehicle"}
    capsys.readouterr()
    assert main(["analyze", str(log_path), "--json"]) in (0, 1)
    out = json.loads(capsys.readouterr().out)
    assert all(row["heading_clock"] == "vehicle" for row in out["safety"]["tracking"])
    assert "resets" in out["estimator"] and isinstance(out["causes"], list)
