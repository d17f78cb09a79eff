"""Regression: a forecast-triggered replan that found only a hold replaced a plan the drone was
following within η by a hold: the drone gave up its last task and its home hold (a gust test:
uav3 0.37 m off its plan, forecast hm.uav3 ρ −0.09 at lag 1.05 s, every correction refused →
hold at t = 9.3 s, still 1.85 m outside its home box at the end). Such a replan now keeps the
plan; a drone beyond η (or already holding) still holds."""

from __future__ import annotations

import math
import threading
from types import SimpleNamespace

from executor.monitor.monitor import Monitor, MonitorOptions
from executor.monitor.options import _Trigger


def _monitor(splices: list, records: list) -> Monitor:
    mon = Monitor.__new__(Monitor)  # only what _commit_single reads
    mon._lock = threading.RLock()
    mon.lost = {}
    mon._fleet_pending = False
    mon.versions = {"uav1": 1}
    mon.references = {"uav1": "plan"}
    mon._resume = {}
    mon._quiet_until = {"uav1": -math.inf}
    mon._settle_at = {}
    mon.threshold = 1.0
    mon.options = MonitorOptions()
    mon.ts = 0.05
    mon.flight = SimpleNamespace(splice=lambda vid, traj, t: splices.append((vid, traj, t)))
    mon._flying_mission = lambda vid: True
    mon._record = lambda trig, result, lat, res, version, message: records.append(
        (result, message))
    mon._publish_plan = lambda *a, **k: None
    mon.plan_version = 1
    return mon


def _hold() -> SimpleNamespace:
    return SimpleNamespace(result="hold", accepted=False, trajectory="hold-trajectory",
                           splice_time=9.3, visits=None, message="holds position")


def test_a_forecast_replan_that_found_only_a_hold_keeps_the_plan() -> None:
    splices: list = []
    records: list = []
    mon = _monitor(splices, records)
    trig = _Trigger("uav1", 0.37, 8.37, 0.0, "forecast: hm.uav1 ρ -0.09 m at lag 1.05 s")
    assert mon._commit_single(trig, _hold(), {"uav1": 1}) == "kept"
    assert not splices and mon.references["uav1"] == "plan"
    assert records[0][0] == "kept" and "within η" in records[0][1]
    assert mon._quiet_until["uav1"] == 8.37 + mon.options.forecast_cooldown


def test_beyond_eta_or_holding_the_hold_is_still_flown() -> None:
    for trig in (_Trigger("uav1", 1.4, 6.5, 0.0, "deviation 1.40 m > η = 1.00 m"),
                 _Trigger("uav1", 0.3, 10.3, 0.0, "holding 0.30 m off its plan: retry",
                          resume=True)):
        splices: list = []
        records: list = []
        mon = _monitor(splices, records)
        assert mon._commit_single(trig, _hold(), {"uav1": 1}) == "hold", trig.reason
        assert splices == [("uav1", "hold-trajectory", 9.3)]
        assert mon.references["uav1"] == "hold-trajectory"
