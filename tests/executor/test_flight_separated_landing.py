"""Separated emergency landings on the mocks, monitor ON: Ctrl-C at the moment two drones are
closest in the built-in plan and at three other times, on PX4 and ArduPilot — the least 3-D
distance between any two vehicles from the interrupt to the end (their own telemetry, as
logged) is at least Γ_dis, the flight's ``landing_separation`` event says the same, and every
vehicle is disarmed on the ground (asked of each mock on a fresh link)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from flight_free_ports import free_tcp_port, mission_on_free_ports
from fly_support import fly_watched

pytestmark = pytest.mark.slow
SPEEDUP = 4.0
#: the moves-aside flights (one failed once at x4 with the other worker flying beside it: no
#: landing_move; its message now prints where each vehicle was when interrupted)
MOVES_SPEEDUP = 2.0


def _closest(plan) -> tuple[float, float]:
    """(mission time, distance) of the closest approach of any two planned trajectories."""
    best = (np.inf, 0.0)
    for a, b in itertools.combinations(sorted(plan.trajectories), 2):
        ta, tb = plan.trajectories[a], plan.trajectories[b]
        d = np.linalg.norm(ta.p - tb.p, axis=1)
        i = int(np.argmin(d))
        if d[i] < best[0]:
            best = (float(d[i]), float(ta.t[i]))
    return best[1], best[0]


def _least_separation(log, t0: float) -> tuple[float, str]:
    """Least 3-D distance of any two vehicles' logged positions after t0 (on a 20 ms grid,
    each track interpolated; from its touchdown — its own landed state — on, a vehicle stands
    where it touched down: its estimate drifts on the ground, PX4's up to 1.2 m)."""
    vids = sorted(log.vehicles)
    t_end = max(float(log.vehicles[v].t[-1]) for v in vids)
    grid = np.arange(t0, t_end, 0.02)
    tracks = {}
    for v in vids:
        lv = log.vehicles[v]
        # the land detector's ON_GROUND: the executor's touchdown event may come seconds
        # later (at the disarm), with the estimate drifted off by then (measured: 0.6 m
        # sideways, 0.3 m up in 4.6 s, which read as 0.97 m from a vehicle landing beside it)
        grounded = [e.t for e in log.events_of("landed_state", v)
                    if e.t > t0 and e.fields.get("landed") == "ON_GROUND"]
        touch = log.events_of("touchdown", v)
        t_touch = min(grounded + [touch[0].t if touch else np.inf])
        g = np.minimum(grid, t_touch)
        tracks[v] = np.column_stack([np.interp(g, lv.t, lv.position[:, j])
                                     for j in range(3)])
    least, which = np.inf, ""
    for a, b in itertools.combinations(vids, 2):
        d = np.linalg.norm(tracks[a] - tracks[b], axis=1)
        i = int(np.argmin(d))
        if d[i] < least:
            least, which = float(d[i]), f"{a}-{b} at t={grid[i]:.2f}"
    return least, which


def _interrupt_at(t_mission: float, level: int | None = None):
    def setup(flight, monitor) -> None:
        k = int(round(t_mission / flight.ts))

        def tick(t) -> None:
            if t.k is not None and t.k >= k and flight.interrupt_level == 0:
                flight.interrupt(level)
        flight.add_tick_callback(tick)
    return setup


@pytest.mark.parametrize("when, autopilot", [
    ("closest", "px4"), ("closest", "ardupilot"), (2.0, "ardupilot"), (5.0, "px4"),
    (7.5, "ardupilot"),
])
def test_ctrl_c_lands_everyone_apart(tmp_path, turbine_plan, when, autopilot) -> None:
    sep = float(turbine_plan.mission.safety.separation)
    t_int = _closest(turbine_plan)[0] if when == "closest" else float(when)
    plan = replace(turbine_plan, mission=mission_on_free_ports(autopilot,
                                                               turbine_plan.mission))
    result, flight, log, monitor, states = fly_watched(
        plan, SPEEDUP, tmp_path, free_tcp_port(), setup=_interrupt_at(t_int))
    assert result.interrupted == 1, result
    assert not result.lost and not result.airborne, (result.lost, result.airborne)
    for s in states.values():
        assert s.safe, s.describe()
    (ev,) = log.events_of("interrupt")
    least, which = _least_separation(log, ev.t)
    assert least >= sep, (least, which)
    (meter,) = log.events_of("landing_separation")
    assert meter.fields["ok"] is True and meter.fields["min_m"] >= sep, meter.text
    assert meter.fields["separation"] == sep
    assert {(p["a"], p["b"]) for p in meter.fields["pairs"]} == \
        set(itertools.combinations(sorted(plan.mission.vehicle_ids), 2))
    # every vehicle went through the executor's landing and reported disarmed
    for vid in plan.mission.vehicle_ids:
        assert log.events_of("disarmed", vid), vid


def _go_and_back(vid: str, start, goal, ts: float, horizon: float, yaw: float = 0.0):
    """Hover at ``start``, fly to ``goal`` (minimum jerk, 1–5 s), hover, back (8–12 s)."""
    from fly_support import quintic

    from planning.trajectory import VehicleTrajectory

    n = int(round(horizon / ts))
    t = np.arange(n + 1) * ts
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    p = np.repeat(start[None, :], n + 1, axis=0)
    v = np.zeros_like(p)
    a = np.zeros_like(p)
    for t0, p0, p1 in ((1.0, start, goal), (8.0, goal, start)):
        mask = t >= t0
        tau = (t[mask] - t0) / 4.0
        s, ds, dds = quintic(0.0, 1.0, tau)
        p[mask] = p0 + np.outer(s, p1 - p0)
        moving = (tau < 1.0)[:, None]
        v[mask] = np.where(moving, np.outer(ds / 4.0, p1 - p0), 0.0)
        a[mask] = np.where(moving, np.outer(dds / 16.0, p1 - p0), 0.0)
    return VehicleTrajectory(vid, t, p, v, a, np.full(n + 1, yaw))


@pytest.mark.parametrize("autopilot, level", [("px4", 1), ("ardupilot", 1), ("px4", 2)])
def test_a_vehicle_above_another_moves_aside_before_it_descends(tmp_path, autopilot,
                                                               level) -> None:
    """The issue's geometry: uav1 1.6 m above uav2 and 0.8 m beside it when the operator
    interrupts; straight down they would end 0.8 m apart. uav2 lands where it is, uav1 flies
    to a clear site first (event ``landing_move``), and they end at least Γ_dis apart; at
    level 2 (land now) the same, without the hold: uav2 lands at once, uav1 shifts first."""
    from fly_support import taskless

    from planning.trajectory import Plan

    mission = taskless(mission_on_free_ports(autopilot))
    sep = float(mission.safety.separation)
    goals = {"uav1": (0.4, 1.3, 2.9), "uav2": (1.2, 1.3, 1.3)}
    trajs = {v.id: _go_and_back(v.id, v.start, goals.get(v.id, v.start), mission.ts,
                                mission.horizon) for v in mission.vehicles}
    plan = Plan(mission=mission, trajectories=trajs, assignment={}, feasible=True)
    result, flight, log, monitor, states = fly_watched(
        plan, MOVES_SPEEDUP, tmp_path, free_tcp_port(), setup=_interrupt_at(6.5, level))
    assert result.interrupted == level and not result.lost and not result.airborne, result
    assert bool(log.events_of("hold")) == (level == 1)
    for s in states.values():
        assert s.safe, s.describe()
    (ev,) = log.events_of("interrupt")
    least, which = _least_separation(log, ev.t)
    assert least >= sep, (least, which)
    moves = log.events_of("landing_move", "uav1")
    tracks = {v: log.vehicles[v] for v in sorted(log.vehicles)}
    where = {v: [round(float(np.interp(ev.t, lv.t, lv.position[:, j])), 2) for j in range(3)]
             for v, lv in tracks.items()}
    assert moves and not log.events_of("landing_move", "uav2"), (
        f"at the interrupt (t={ev.t:.2f}): {where}; "
        + "; ".join(e.text for e in log.events if e.t >= ev.t - 0.5))
    (meter,) = log.events_of("landing_separation")
    assert meter.fields["ok"] and meter.fields["min_m"] >= sep
