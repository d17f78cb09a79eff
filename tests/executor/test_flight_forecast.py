"""Replanning before a specification fails and splice times from a high quantile of the
measured latencies (monitor side). Ports from tests/ports.py (only the slow flight binds them)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from fly_support import fly_with_mocks, mission_on_ports, out_and_back, quintic, taskless
from ports import free_block

from executor.bus.bus import Bus
from executor.monitor.monitor import MonitorOptions, attach
from executor.monitor.prediction import best_lag, forecast_specs, stay_robustness
from planning.replan import task_units
from planning.trajectory import Plan, TaskVisit, VehicleTrajectory


def _late_return_plan(mission) -> Plan:
    """uav2: hover until 7 s, 1.2 m out along +x in 3 s, back in 3 s, at rest at T_N: on
    time it is back in its home box by 11.5 s (the home hold is [12, 13] s); about 0.9 s late
    it is not. The others: a short hop early on."""
    m = mission
    ts = m.ts
    n = m.timing.steps
    t = np.arange(n + 1) * ts
    trajs = {}
    for i, v in enumerate(m.vehicles):
        start = np.asarray(v.start, float)
        if v.id != "uav2":
            trajs[v.id] = out_and_back(v.id, start, ts, m.horizon, np.array([0.5, 0.0, 0.0]),
                                       yaw=0.3 + 0.4 * i)
            continue
        p = np.repeat(start[None, :], n + 1, axis=0)
        vel = np.zeros_like(p)
        acc = np.zeros_like(p)
        for t0, sign in ((7.0, 1.0), (10.0, -1.0)):
            mask = t >= t0
            tau = (t[mask] - t0) / 3.0
            s_, ds, dds = quintic(0.0, 1.0, tau)
            moving = (tau < 1.0).astype(float)
            p[mask, 0] += sign * 1.2 * s_
            vel[mask, 0] += sign * 1.2 * ds / 3.0 * moving
            acc[mask, 0] += sign * 1.2 * dds / 9.0 * moving
        trajs[v.id] = VehicleTrajectory(v.id, t, p, vel, acc, np.full(n + 1, 0.3 + 0.4 * i))
    return Plan(mission=m, trajectories=trajs,
                assignment={v.id: [TaskVisit("none", "target", 0.0, 0.0, 0.0)]
                            for v in m.vehicles}, feasible=True)


def test_best_lag_recovers_a_delay() -> None:
    m = taskless(mission_on_ports(free_block(70)))
    ref = _late_return_plan(m).trajectories["uav2"]
    rng = np.random.default_rng(0)
    t = np.arange(7.5, 9.5, m.ts)
    p = np.column_stack([np.interp(t - 0.6, ref.t, ref.p[:, j]) for j in range(3)])
    p += rng.normal(0.0, 0.02, p.shape)
    lag, rms = best_lag(t, p, ref)
    assert lag == pytest.approx(0.6, abs=0.05) and rms < 0.05


def _with_narrow_home(mission, vid: str = "uav2", half: float = 0.6):
    """``vid``'s home box ±``half`` m around its start in x and y (the 1.2 m box the late
    return plan is built against; the shipped scenario's boxes are wider)."""
    from planning.mission import Box

    vehicles = []
    for v in mission.vehicles:
        if v.id == vid:
            x, y = v.start[0], v.start[1]
            box = Box(min=[x - half, y - half, v.home.lo[2]], max=[x + half, y + half,
                                                                   v.home.hi[2]])
            v = v.model_copy(update={"home": box})
        vehicles.append(v)
    return mission.model_copy(update={"vehicles": tuple(vehicles)})


def test_forecast_flags_the_home_hold_missed_at_the_current_lag() -> None:
    m = _with_narrow_home(taskless(mission_on_ports(free_block(70))))
    plan = _late_return_plan(m)
    ref = plan.trajectories["uav2"]
    v = m.vehicle("uav2")
    n = len(ref.t)
    ts = m.ts
    k_now = int(round(10.0 / ts))
    home_steps = int(round(m.timing.home_hold / ts))
    for lag, at_risk in ((0.0, False), (0.8, True)):
        flown = np.full((n, 3), np.nan)
        tk = np.arange(k_now + 1) * ts
        flown[: k_now + 1] = np.column_stack([np.interp(tk - lag, ref.t, ref.p[:, j])
                                              for j in range(3)])
        (hm,) = forecast_specs(ref, flown, k_now, lag, [], (v.home.lo, v.home.hi), home_steps,
                               ts, "uav2")
        assert hm.name == "hm.uav2" and hm.planned > 0
        assert hm.at_risk is at_risk, (lag, hm)


def test_forecast_of_a_dwell_cut_short() -> None:
    """A target the reference stays in for exactly its dwell + 0.3 s: at 0.5 s of lag the
    stay is still whole (just later), but a forecast that leaves early by a push is not."""
    m = mission_on_ports(free_block(70))
    unit = task_units(m)["T2"]
    n_dwell = int(round(unit.duration / m.ts))
    inside = 0.5 * (unit.lo + unit.hi)
    margin = np.full(60, -0.1)
    margin[10:10 + n_dwell + 1] = 0.2
    assert stay_robustness(margin, n_dwell) == pytest.approx(0.2)
    margin[15] = -0.05
    assert stay_robustness(margin, n_dwell) == pytest.approx(-0.05)
    assert unit.inside(inside)


def test_latency_model_expects_a_high_quantile() -> None:
    """The monitor's one latency model (the replanner's): the prior (or a slower first
    measurement) until a few are in, then a high quantile, not the median."""
    from planning.replan import LatencyModel

    model = LatencyModel(prior={"single": 0.3}, cap={"single": 10.0})
    assert model.expected("single") == 0.3
    model.observe("single", 0.5)
    assert model.expected("single") == 0.5  # the prior until a few measurements, or a slower one
    rng = np.random.default_rng(1)
    samples = np.concatenate([rng.uniform(0.05, 0.1, 37), [0.4, 0.45, 0.5]])
    model = LatencyModel(prior={"single": 0.3}, cap={"single": 10.0})
    for x in samples:
        model.observe("single", float(x))
    assert model.expected("single") > float(np.median(samples)) * 3
    assert (samples <= model.expected("single")).mean() >= 0.94


@pytest.mark.slow
def test_a_drone_lagging_its_home_hold_is_replanned_before_it_fails(tmp_path) -> None:
    """400 ms of latency each way on uav2's link: it flies (and is seen) ~0.9 s behind its
    plan, within η the whole time, but would reach its home box after the home hold starts.
    The monitor replans it from a forecast, saying so in the event."""
    base = free_block(70)
    mission = taskless(mission_on_ports(base))
    plan = _late_return_plan(mission)
    endpoint = f"tcp/127.0.0.1:{base + 50}"
    bus = Bus.open(plan.mission.name, listen=[endpoint])
    monitors = []
    try:
        result, _flight, log = fly_with_mocks(
            plan, 2.0, tmp_path, extra={"uav2": ["--latency=400"]},
            setup=lambda f: monitors.append(attach(f, plan, bus,
                                                   MonitorOptions(prebuild=False,
                                                                  lost_timeout=5.0))))
    finally:
        for mon in monitors:
            mon.close()
        time.sleep(0.1)
        bus.close()
    assert result.stage == "done" and not result.lost, result.problems
    replans = log.events_of("replan")
    forecast = [e for e in replans if str(e.fields.get("trigger", "")).startswith("forecast")]
    assert forecast, [e.fields.get("trigger") for e in replans]
    first = forecast[0]
    assert first.vehicle == "uav2" and "hm.uav2" in first.fields["trigger"]
    assert first.fields["deviation"] < mission.safety.replan_threshold
    assert first.fields["lag"] > 0.4
    assert first.fields["predicted"]["hm.uav2"] <= 0 < first.fields["planned"]["hm.uav2"]
    assert {e.vehicle for e in forecast} == {"uav2"}
    assert "expected_latency" in first.fields
