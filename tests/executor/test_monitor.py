"""The monitor against sitl_mock with injected faults: gust → replan, link cut → attrition,
packet loss; plus its task tracking and options without MAVLink.

Ports: a block per test from tests/ports.py: mocks at base + i, the test's bus at base + 50.
The disturbances are placed from the plan itself (which drone, when, which way), so the tests
do not depend on the details of the optimiser's current plan; their times are converted to the
mocks' arming clock with fly_support's ARMING_TO_MISSION_* (PX4 mock: arm, climb 1 m, turn,
settle at the first sample).
"""

from __future__ import annotations

import argparse
import collections
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fly_support import (
    ARMING_TO_MISSION_TURBINE_NO_WANDER,
    check_arming_offset,
    fly_with_mocks,
)
from ports import free_block

from executor.analysis.analysis import analyze_file
from executor.bus.bus import Bus
from executor.cli.commands.fly import add_monitor_arguments
from executor.flight.flight import FlightOptions
from executor.monitor.monitor import (
    MonitorArgumentError,
    MonitorOptions,
    TaskTracker,
    attach,
    options_from_args,
)
from planning.mission import Mission
from planning.replan import route_units, service_window, task_units
from planning.trajectory import Plan

BUS_OFFSET = 50
# a gust of 22 m/s on the earlier mock's drag of 0.3 /s pushed as 6.6 m/s does on the PX4
# SIH-like airframe's 1 /s (the force is drag × wind): the same push, > η off the plan
GUST_MAGNITUDE = 6.6


# ---- without MAVLink --------------------------------------------------------------------------


def test_task_tracker_needs_the_whole_dwell_inside(turbine):
    m = turbine
    target = m.targets[0]
    vid = m.capable_vehicles(target.requires)[0]
    c = target.center
    tr = TaskTracker(m)
    ts = m.ts
    # in for 0.9 s, out, in again for the full dwell
    t = 0.0
    for _ in range(int(round(0.9 / ts))):
        tr.update(vid, t, c)
        t += ts
    tr.update(vid, t, c + np.array([0.0, 0.0, 10.0]))
    assert not tr.is_done(target.id)
    t += ts
    newly: list[str] = []
    for _ in range(int(round(target.dwell / ts)) + 1):
        newly += tr.update(vid, t, c)
        t += ts
    assert target.id in newly and tr.done()[target.id][0] == vid
    # a drone that may not serve a target never does it
    zoom = next((tg for tg in m.targets if tg.requires), None)
    if zoom is not None:
        other = next(v for v in m.vehicle_ids if v not in m.capable_vehicles(zoom.requires))
        tr2 = TaskTracker(m)
        for i in range(100):
            tr2.update(other, i * ts, zoom.center)
        assert not tr2.is_done(zoom.id)


def test_task_tracker_blade_side_needs_the_standoff_band(turbine):
    """A sweep counts only inside the coverage box AND at Γ_bla ± ε from the surface (eq. 3f)."""
    blade = turbine.blades[0]
    # a narrow band Γ ± 0.2 m through the side's leading edge, so part of the box is outside it
    d_le = blade.sides[0].distance(blade.sides[0].leading_edge)
    narrow = blade.model_copy(update={"standoff": d_le, "margin": 0.2})
    m = turbine.model_copy(update={"blades": (narrow,) + turbine.blades[1:]})
    side = narrow.sides[0]
    vid = m.capable_vehicles(narrow.requires)[0]
    n = np.asarray(side.normal)
    ts = m.ts
    steps = int(round(narrow.sweep_time / ts)) + 2
    le, rs = np.asarray(side.leading_edge), np.asarray(side.rotor_shaft)
    path = [le + (rs - le) * i / steps for i in range(steps + 1)]
    off = [p + 0.5 * n for p in path]  # 0.5 m further out: out of the narrow band
    assert all(side.coverage.contains(q) for q in off)  # ...but still in the coverage box
    assert all(abs(side.distance(p) - narrow.standoff) < 0.2 for p in path)
    outside = TaskTracker(m)
    for i, q in enumerate(off):
        outside.update(vid, i * ts, q)
    assert not outside.is_done(side.id)
    inside = TaskTracker(m)
    for i, p in enumerate(path):
        inside.update(vid, i * ts, p)
    assert inside.is_done(side.id)


def test_monitor_arguments():
    p = argparse.ArgumentParser()
    add_monitor_arguments(p)
    args = p.parse_args(["--bus", "tcp/127.0.0.1:7447", "--no-replan", "--lost-timeout", "2.5"])
    opts = options_from_args(args)
    assert args.bus == "tcp/127.0.0.1:7447" and not opts.replan and opts.lost_timeout == 2.5
    defaults = options_from_args(p.parse_args([]))
    assert defaults.replan and defaults.lost_timeout == MonitorOptions.lost_timeout
    # the option's type refuses it when parsed (one line, exit 2); options_from_args still
    # refuses a namespace built another way
    with pytest.raises(SystemExit):
        p.parse_args(["--lost-timeout", "0"])
    with pytest.raises(MonitorArgumentError, match="--lost-timeout"):
        options_from_args(argparse.Namespace(lost_timeout=0.0))


# ---- plans and placing the faults -------------------------------------------------------------


def _on_ports(plan: Plan, base: int) -> Plan:
    """The plan on mocks at base..; the drag feed-forward starts at the mock airframe's drag
    (PX4 SIH's 1 /s, as ``executor demo`` starts it), so the drones fly their plans on time."""
    vehicles = tuple(v.model_copy(update={"url": f"udpin://127.0.0.1:{base + i}",
                                          "autopilot": "px4", "sysid": i + 1,
                                          "drag_feedforward": 1.0})
                     for i, v in enumerate(plan.mission.vehicles))
    return replace(plan, mission=plan.mission.model_copy(update={"vehicles": vehicles}))


def _windows(plan: Plan, vid: str) -> list[tuple[int, int, str]]:
    units = task_units(plan.mission)
    traj = plan.trajectories[vid]
    return sorted((w[0], w[1], u) for u in route_units(plan.assignment[vid])
                  if (w := service_window(units[u], traj.p, plan.mission.ts)) is not None)


def _clearance(m: Mission, p: np.ndarray) -> float:
    """Distance of p to the nearest obstacle box or workspace face (m)."""
    ws = m.world.workspace
    out = float(np.min(np.minimum(p - ws.lo, ws.hi - p)))
    for o in m.obstacles:
        out = min(out, -o.signed_distance(p))
    return out


def pick_gust(plan: Plan, duration: float, push: float = 1.5) -> tuple[str, float, float]:
    """(drone, mission time, bearing °) of a horizontal gust in a transit of one drone, away
    from its tasks, across or along its motion, the way with the most room for a ``push``."""
    m = plan.mission
    ts = m.ts
    n_g = int(round((duration + 0.5) / ts))
    best: tuple[float, str, float, float] | None = None
    for vid, traj in plan.trajectories.items():
        busy = np.zeros(len(traj.t), bool)
        for s, e, _u in _windows(plan, vid):
            busy[max(0, s - 10):e + 11] = True
        for k0 in range(int(2.0 / ts), len(traj.t) - int(5.0 / ts), 5):
            seg = slice(k0, k0 + n_g)
            if busy[seg].any():
                continue
            v = traj.v[k0 + n_g // 2, :2]
            if np.linalg.norm(v) < 0.2:
                continue
            along = v / np.linalg.norm(v)
            perp = np.array([-along[1], along[0]])
            for d in (perp, -perp, along, -along):
                d3 = np.array([d[0], d[1], 0.0])
                room = min(_clearance(m, p + push * d3) for p in traj.p[seg])
                for o, tr in plan.trajectories.items():
                    if o != vid:
                        room = min(room, float(np.min(np.linalg.norm(
                            tr.p[seg] - (traj.p[seg] + push * d3), axis=1)))
                            - m.safety.separation)
                if best is None or room > best[0]:
                    bearing = math.degrees(math.atan2(d[0], d[1]))  # towards, cw from north
                    best = (room, vid, k0 * ts, bearing)
    assert best is not None and best[0] > 0.3, f"no room for a gust in this plan ({best})"
    return best[1], best[2], best[3]


def pick_cut(plan: Plan, timeout: float) -> tuple[str, float]:
    """(drone, mission time) to cut a drone's link: after it served one task, as long before
    it serves its last as possible (flown tracks wander into neighbouring target boxes and may
    serve a unit earlier than planned: the margin keeps a task to hand over), with time left
    for the others. "Served" as the monitor and the analysis decide it (planning.task_service
    on the planned tracks)."""
    from planning.task_service import task_service

    m = plan.mission
    served: dict[str, list[float]] = {}
    for row in task_service(m, plan.trajectories):
        if row.done_at is not None and row.vehicle is not None:
            served.setdefault(row.vehicle, []).append(row.done_at)
    best: tuple[float, str, float] | None = None
    for vid, times in served.items():
        times.sort()
        if len(times) < 2:
            continue
        t_cut = max(times[0] + 0.4, 3.0)
        if t_cut > times[-1] - 0.5:
            continue
        left = m.horizon - (t_cut + timeout)
        if left < 8.0:
            continue
        margin = times[-1] - t_cut
        if best is None or margin > best[0]:
            best = (margin, vid, t_cut)
    assert best is not None, "no drone to cut in this plan"
    return best[1], best[2]


def _faults(tmp: Path, name: str, events: list[str]) -> str:
    path = tmp / f"{name}.yaml"
    path.write_text("clock: arming\nevents:\n" + "".join(f"  - {e}\n" for e in events))
    return str(path)


@pytest.fixture(scope="module")
def spare_plan(turbine) -> Plan:
    """The turbine without its zoom targets and T_N = 20 s: room to take over a lost drone's
    tasks (the 13 s mission is planned to the second)."""
    from planning.optimizer import plan_mission

    m = turbine.model_copy(update={
        "targets": tuple(t for t in turbine.targets if not t.requires),
        "timing": turbine.timing.model_copy(update={"horizon": 20.0})})
    plan = plan_mission(m)
    assert plan.feasible, plan.stats.get("failing_specs")
    from solver_cache import warm_solver_cache

    warm_solver_cache(plan.mission)
    return plan


# ---- flying ----------------------------------------------------------------------------------


@dataclass
class Flown:
    result: Any
    flight: Any
    log: Any
    monitor: Any
    analysis: Any
    statuses: dict[str, list[tuple[float | None, float, int]]]
    events: Any
    plans: Any
    end_states: dict[str, Any]  # vehicle -> executor.flight.endstate.EndState after the flight


def gust_faults(plan: Plan, tmp: Path, duration: float) -> tuple[str, float, dict[str, str]]:
    """(drone, mission time, faults by drone) of a GUST_MAGNITUDE gust of ``duration`` s where
    :func:`pick_gust` puts it, on the mock's arming clock of the built-in plan."""
    vid, t_gust, bearing = pick_gust(plan, duration)
    faults = {vid: _faults(tmp, "gust", [
        f"{{at: {ARMING_TO_MISSION_TURBINE_NO_WANDER + t_gust:.2f}, kind: gust, "
        f"bearing_deg: {bearing:.1f}, "
        f"magnitude: {GUST_MAGNITUDE}, duration: {duration}}}"])}
    return vid, t_gust, faults


def fly_monitored(plan: Plan, speedup: float, tmp: Path, base: int,
                  faults: dict[str, str] | None = None, options: MonitorOptions | None = None,
                  flight_options: FlightOptions | None = None) -> Flown:
    """Fly ``plan`` on mocks at ports base.. with a monitor on a bus at base + 50, and a second
    node on that bus recording what it sees."""
    plan = _on_ports(plan, base)
    endpoint = f"tcp/127.0.0.1:{base + BUS_OFFSET}"
    bus = Bus.open(plan.mission.name, listen=[endpoint])
    watcher = Bus.open(plan.mission.name, connect=[endpoint])
    statuses: dict[str, list[tuple[float | None, float, int]]] = collections.defaultdict(list)
    watcher.subscribe_status(lambda s: statuses[s.vehicle].append(
        (s.t_mission, time.monotonic(), s.plan_version)))
    events = watcher.event_log(2000)
    plans = watcher.plan_cache()
    monitors = []
    # the estimator's hover wander off (its 1 Hz heartbeat and the rest stay on): these tests
    # judge the monitor's decisions on the flown result's safety margins (dis, obs), which the
    # planner keeps at ζ = 0.2 m — less than PX4's 0.3-0.4 m wander would take
    extra = {vid: ["--realism-off=wander"] for vid in plan.mission.vehicle_ids}
    for vid, path in (faults or {}).items():
        extra[vid] += ["--faults", path]
    states: dict[str, Any] = {}
    try:
        result, flight, log = fly_with_mocks(
            plan, speedup, tmp, options=flight_options, extra=extra, probe=states,
            setup=lambda f: monitors.append(attach(f, plan, bus, options)))
    finally:
        for mon in monitors:
            mon.close()
        time.sleep(0.2)
        watcher.close()
        bus.close()
    return Flown(result, flight, log, monitors[0], analyze_file(tmp / "flight.mcap"), statuses,
                 events, plans, states)


def _landed(f: Flown, skip: tuple[str, ...] = ()) -> None:
    """Every vehicle (but ``skip``) reports itself on the ground and disarmed after the
    flight (asked on a fresh link)."""
    bad = [st.describe() for vid, st in f.end_states.items() if vid not in skip and not st.safe]
    assert not bad, bad


def _status_rate(samples: list[tuple[float | None, float, int]], t0: float, t1: float) -> float:
    """Arrival rate (Hz, wall clock) of the statuses of mission times [t0, t1]."""
    wall = [w for t, w, _ in samples if t is not None and t0 <= t <= t1]
    return (len(wall) - 1) / (wall[-1] - wall[0]) if len(wall) > 1 else 0.0


def _safety_ok(analysis) -> None:
    bad = {s.name: s.flown for s in analysis.specs if s.category in ("ws", "obs", "dis")
           and not s.flown > 0}
    assert not bad, f"safety violated in flight: {bad}"
    assert all(p.ok for p in analysis.safety.pairs), analysis.safety.pairs


@pytest.mark.slow
def test_gust_replans_that_drone_only_and_the_mission_holds(tmp_path, turbine_plan):
    plan = turbine_plan
    m = plan.mission
    duration = 1.5
    vid, t_gust, faults = gust_faults(plan, tmp_path, duration)
    # faults sit on the mock's arming clock: the mission clock must not wait for the solvers
    # (they are still built at attach and ready long before the gust)
    f = fly_monitored(plan, 2.0, tmp_path, free_block(70), faults,
                      MonitorOptions(wait_for_solvers=False))
    assert f.result.stage == "done" and f.result.ok, (f.result.problems, f.result.lost)
    check_arming_offset(f.log, expected=ARMING_TO_MISSION_TURBINE_NO_WANDER)
    replans = f.log.events_of("replan")
    assert replans, f"no replan ({vid} gust at t={t_gust:.2f} s)"
    # exactly that drone replanned, because it was pushed beyond η
    assert {e.vehicle for e in replans} == {vid}
    eta = m.safety.replan_threshold
    assert replans[0].fields["deviation"] > eta
    assert t_gust < replans[0].t < t_gust + duration + 2.0
    for e in replans:  # the fields `executor analyze` reads
        assert {"deviation", "latency", "result", "robustness"} <= set(e.fields)
    results = [e.fields["result"] for e in replans]
    assert "rejoined" in results and not {"hold", "rest_of_mission"} & set(results), \
        [e.fields for e in replans]
    assert [r.vehicle for r in f.analysis.replans] == [e.vehicle for e in replans]
    # it rejoined the plan: after the last rejoin it flies the plan again
    last = [e for e in replans if e.fields["result"] == "rejoined"][-1]
    t_back = last.fields["rejoin_time"] + 1.0  # settled
    flown = f.analysis.flown[vid]
    after = flown.t >= t_back
    assert after.any()
    gap = np.linalg.norm(flown.p[after] - plan.trajectories[vid].p[:len(flown.t)][after], axis=1)
    assert gap.max() < 0.5, (  # what a failure needs to be read: the gap's time, the replans
        float(gap.max()), float(flown.t[after][np.argmax(gap)]), -f.log.events_of("armed")[0].t,
        [(round(e.t, 2), e.fields["method"], e.fields["result"], e.fields.get("rejoin_time"))
         for e in replans])
    # the others kept their plans
    assert all(f.monitor.versions[o] == plan.version for o in m.vehicle_ids if o != vid)
    # every target and blade sweep is still satisfied, and nothing unsafe happened
    tasks = {s.name: s.flown for s in f.analysis.specs if s.category in ("tr", "bla")}
    assert tasks and min(tasks.values()) > 0, tasks
    assert all(t.done for t in f.analysis.tasks), [t for t in f.analysis.tasks if not t.done]
    _safety_ok(f.analysis)
    # a second node on the bus saw it all: statuses >= 5 Hz, the new plan, the replan event
    for o in m.vehicle_ids:
        assert _status_rate(f.statuses[o], 0.5, m.horizon - 0.5) >= 5.0, o
    assert f.plans.get(vid).plan_version > plan.version
    assert any(r.event.kind == "replan" and r.event.vehicle == vid for r in f.events.recent())
    # one design: the replanner's deadline was kept, the method is in the event, no late splice
    for e in replans:
        assert e.fields["method"] in ("optimised", "min_jerk", "hold"), e.fields
        assert "hit_deadline" in e.fields and "limits" in e.fields
    assert "late" not in results and all("deadline_slack" in e.fields for e in replans)
    _landed(f)


def test_a_rejoin_is_checked_once_for_having_settled() -> None:
    """The settle check: due settle_check s after the rejoin, once; a replan only when the
    drone is still more than settle_fraction x η off its plan."""
    from executor.monitor.triggers import _Triggers

    class Probe(_Triggers):
        def __init__(self) -> None:
            self.options = MonitorOptions()
            self.threshold = 1.0
            self._settle_at = {"uav1": 9.8, "uav2": 9.8}

    t = Probe()
    assert t._unsettled("uav1", 9.7, 0.9) is None and "uav1" in t._settle_at  # not due yet
    text = t._unsettled("uav1", 9.8, 0.6)
    assert text is not None and text.startswith("not settled: 0.60 m") and "0.50 m" in text
    assert t._unsettled("uav1", 9.85, 0.6) is None  # once
    assert t._unsettled("uav2", 9.9, 0.4) is None and "uav2" not in t._settle_at  # settled
    assert t._unsettled("uav3", 9.9, 5.0) is None  # never rejoined


@pytest.mark.slow
def test_a_drone_still_off_its_plan_after_its_rejoin_is_replanned_from_where_it_is(
        tmp_path, turbine_plan):
    """A gust winds up the autopilot's velocity integrator; the drone overshoots its rejoin
    and flies its plan off it, within η (seen: 0.6 m for 2 s, no forecast trigger). With the
    forecast off and a settle tolerance of 5 cm (so that the check is sure to act), the drone
    is replanned once more from where it is 1 s after its rejoin, and the mission holds."""
    plan = turbine_plan
    duration = 1.5
    vid, t_gust, faults = gust_faults(plan, tmp_path, duration)
    f = fly_monitored(plan, 2.0, tmp_path, free_block(70), faults,
                      MonitorOptions(wait_for_solvers=False, forecast=False,
                                     settle_fraction=0.05))
    assert f.result.stage == "done" and f.result.ok, (f.result.problems, f.result.lost)
    replans = f.log.events_of("replan")
    assert {e.vehicle for e in replans} == {vid}
    first = replans[0]
    assert first.fields["trigger"].startswith("deviation") and first.fields["result"] == \
        "rejoined", first.fields
    settled = [e for e in replans if str(e.fields["trigger"]).startswith("not settled")]
    assert settled, [e.fields["trigger"] for e in replans]
    due = first.fields["rejoin_time"] + MonitorOptions().settle_check
    assert settled[0].fields["t_trigger"] >= due - 1e-6
    assert settled[0].fields["deviation"] > 0.05 * plan.mission.safety.replan_threshold
    assert not {"hold", "rest_of_mission", "late"} & {e.fields["result"] for e in replans}
    assert all(t.done for t in f.analysis.tasks), [t for t in f.analysis.tasks if not t.done]
    _safety_ok(f.analysis)
    _landed(f)


@pytest.mark.slow
def test_link_cut_for_good_the_others_take_over(tmp_path, spare_plan):
    plan = spare_plan
    m = plan.mission
    timeout = 1.5
    vid, t_cut = pick_cut(plan, timeout)
    # the cut is placed on the mock's arming clock (this plan starts as the built-in one: the
    # same first samples, the same turn)
    faults = {vid: _faults(tmp_path, "cut", [
        f"{{at: {ARMING_TO_MISSION_TURBINE_NO_WANDER + t_cut:.2f}, kind: link_cut, "
        f"duration: forever}}"])}
    f = fly_monitored(plan, 1.0, tmp_path, free_block(70), faults,
                      MonitorOptions(lost_timeout=timeout, wait_for_solvers=False))
    assert f.result.stage == "done" and f.result.lost == [vid], (f.result.problems,
                                                                  f.result.lost)
    check_arming_offset(f.log, expected=ARMING_TO_MISSION_TURBINE_NO_WANDER)
    assert 0.0 < float(f.log.vehicles[vid].t[-1]) < m.horizon - 2.0
    lost = f.log.events_of("vehicle_lost")
    assert [e.vehicle for e in lost] == [vid]
    # marked lost within the timeout of its last position
    last_seen = float(f.log.vehicles[vid].t[-1])
    assert 0.0 < lost[0].t - last_seen <= timeout + 0.5, (lost[0].t, last_seen)
    assert [x["vehicle"] for x in f.analysis.losses] == [vid]
    assert any(r.event.kind == "vehicle_lost" and r.event.vehicle == vid
               for r in f.events.recent())
    # its tasks left were reassigned, nothing was dropped, and the others flew them
    assert not f.log.events_of("tasks_dropped")
    reassigned = [e for e in f.log.events_of("replan") if e.fields["result"] == "reassigned"]
    # only the survivors whose tasks changed get a new trajectory
    assert reassigned and {e.vehicle for e in reassigned} <= set(m.vehicle_ids) - {vid}
    done_by_lost = {t.side_id or t.task_id for t in f.analysis.tasks if t.vehicle == vid
                    and t.done and t.start is not None and t.start + t.required <= last_seen}
    route = route_units(plan.assignment[vid])
    taken_over = [u for u in route if u not in done_by_lost]
    assert taken_over, "the cut left the drone nothing to hand over"
    for t in f.analysis.tasks:
        assert t.done, t
        if (t.side_id or t.task_id) in taken_over:
            assert t.vehicle != vid, t
    _safety_ok(f.analysis)
    assert not [e for e in f.log.events_of("replan") if e.fields["result"] == "late"]
    assert all("deadline_slack" in e.fields and "method" in e.fields for e in reassigned)
    _landed(f, skip=(vid,))  # its link is cut for good: it cannot be asked


@pytest.mark.slow
def test_twenty_percent_packet_loss_on_every_link(tmp_path, turbine_plan):
    plan = turbine_plan
    m = plan.mission
    path = tmp_path / "loss.yaml"
    path.write_text("clock: boot\nevents:\n  - {at: 0, kind: packet_loss, percent: 20, "
                    "direction: both}\n")
    f = fly_monitored(plan, 2.0, tmp_path, free_block(70), dict.fromkeys(m.vehicle_ids, str(path)),
                      flight_options=FlightOptions(max_loss=0.35))
    assert f.result.stage == "done" and f.result.ok, (f.result.problems, f.result.lost)
    assert not f.log.events_of("vehicle_lost")
    losses = [link.loss_pct for link in f.analysis.links]
    assert all(x is not None and x > 10.0 for x in losses), losses  # the loss was real
    assert all(t.done for t in f.analysis.tasks), [t for t in f.analysis.tasks if not t.done]
    assert f.analysis.robustness > 0, {s.name: s.flown for s in f.analysis.specs}
    _safety_ok(f.analysis)
    for o in m.vehicle_ids:
        assert _status_rate(f.statuses[o], 0.5, m.horizon - 0.5) >= 5.0, o
    _landed(f)
