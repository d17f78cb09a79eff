"""Ctrl-C in every phase, with the monitor ON: every vehicle ends disarmed on the ground, as the
mocks themselves report it (issue 10 §1).

Each test flies the hover plans of ``fly_support`` on three mocks with a monitor on a bus,
interrupts in one phase, then asks every mock on a fresh link (HEARTBEAT armed flag,
EXTENDED_SYS_STATE landed state) and reads the flight log: each vehicle the executor armed was
landed (or disarmed on the ground) and reported ``disarmed``, nothing was declared lost, no
attrition or replan was started by the executor's own hold or land.

Ports: a block per test from tests/ports.py: mocks at base + i, the test's bus at base + 50.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fly_support import (
    ARMING_TO_MISSION_NO_WANDER,
    fly_watched,
    mission_on_ports,
    out_and_back_plan,
    taskless,
)
from ports import free_block

from executor.flight.flight import Flight, FlightOptions
from executor.monitor.monitor import MonitorOptions
from planning.plan_io import write_plan
from vehicles.autopilots import CommandError, CommandResult

pytestmark = pytest.mark.slow
BUS_OFFSET = 50
SPEEDUP = 5.0


NO_WANDER = ["--realism-off=wander"]


def _fly(tmp: Path, base: int, *, autopilot: str = "px4", flight_class=None, setup=None,
         options: FlightOptions | None = None, monitor_options: MonitorOptions | None = None,
         extra=None, before_probe=None, mission=None, plan=None):
    """Fly the hover plans (or ``plan``, moved to these ports) on mocks at base.. with a
    monitor; returns (result, flight, log, monitor, end states asked of the mocks)."""
    mission = mission or mission_on_ports(base, autopilot)
    plan = replace(plan, mission=mission) if plan is not None else out_and_back_plan(mission)
    # the monitor's default here: lost after 5 s of vehicle time; what is tested is the
    # executor's own hold and land
    return fly_watched(plan, SPEEDUP, tmp, base + BUS_OFFSET, monitor_options=monitor_options,
                       options=options, extra=extra, setup=setup, flight_class=flight_class,
                       before_probe=before_probe)


def _check_down(result, flight, log, states, armed: list[str], level: int = 1) -> None:
    """Every mock disarmed on the ground (asked), the log shows each armed vehicle's land (or
    disarm on the ground) and its ``disarmed`` event; nothing lost or replanned by our own
    hold/land."""
    assert result.interrupted == level, result
    assert not result.lost, result.lost
    assert not result.airborne, result.airborne
    for s in states.values():
        assert s.safe, s.describe()
    t_int = min(e.t for e in log.events_of("interrupt"))
    for kind in ("vehicle_lost", "offboard_lost", "tasks_dropped"):
        assert not log.events_of(kind), [e.text for e in log.events_of(kind)]
    for e in log.events_of("replan"):
        assert e.t < t_int or e.fields.get("result") == "aborted", e.fields
    assert not [e for e in log.events_of("splice") if e.t > t_int]
    for vid in armed:
        v = log.vehicles[vid]
        ap = flight.drivers[vid].autopilot
        land = list(ap.mode_params(ap.land_mode))
        landed = [c for c in v.commands if c["command"] == "MAV_CMD_DO_SET_MODE"
                  and c["result"] == "MAV_RESULT_ACCEPTED" and c["params"][:len(land)] == land]
        disarm = [c for c in v.commands if c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM"
                  and c["params"][0] == 0.0 and c["result"] == "MAV_RESULT_ACCEPTED"]
        assert landed or disarm, (vid, v.commands)
        assert log.events_of("disarmed", vid), vid
        assert not v.armed[-1], vid
    kinds = [e.kind for e in log.events]
    assert "landed" in kinds or not armed


def _modes_after(log, vid: str, t0: float) -> list[list[float]]:
    return [c["params"][1:3] for c in log.vehicles[vid].commands
            if c["command"] == "MAV_CMD_DO_SET_MODE" and c["t"] >= t0]


PX4_LOITER, PX4_LAND = [4.0, 3.0], [4.0, 6.0]


# ---- one test per phase -------------------------------------------------------------------------


class InterruptInConnect(Flight):
    def connect(self) -> None:
        self.interrupt()
        super().connect()


class InterruptInPreflight(Flight):
    def preflight(self) -> list[str]:
        self.interrupt()
        return super().preflight()


class InterruptAfterArming(Flight):
    def take_control(self) -> None:
        super().take_control()
        self.interrupt()


@pytest.mark.parametrize("phase, flight_class", [
    ("connect", InterruptInConnect),
    ("preflight", InterruptInPreflight),
])
def test_interrupt_before_arming_arms_nothing(tmp_path, phase, flight_class) -> None:
    result, _flight, log, _monitor, states = _fly(tmp_path, free_block(70),
                                                  flight_class=flight_class)
    _check_down(result, _flight, log, states, armed=[])
    assert result.stage in ("connect", "preflight"), result.stage
    for vid, v in log.vehicles.items():
        assert not any(c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM" for c in v.commands), vid
        assert len(v.position) == 0 or np.all(v.position[:, 2] < 0.05), vid


def test_interrupt_when_armed_on_the_ground_disarms(tmp_path) -> None:
    result, flight, log, _monitor, states = _fly(tmp_path, free_block(70),
                                                 flight_class=InterruptAfterArming)
    vids = flight.mission.vehicle_ids
    _check_down(result, flight, log, states, armed=vids)
    for vid in vids:
        v = log.vehicles[vid]
        assert np.all(v.position[:, 2] < 0.1), vid  # never left the ground
        assert not _modes_after(log, vid, min(e.t for e in log.events_of("interrupt"))), vid
        assert any(c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM" and c["params"][0] == 0.0
                   for c in v.commands), vid


def _interrupt_when(cond):
    """A setup that interrupts once ``cond(flight, tick)`` holds (on the hook thread)."""
    def setup(flight, monitor) -> None:
        def tick(t) -> None:
            if flight.interrupt_level == 0 and cond(flight, t):
                flight.interrupt()
        flight.add_tick_callback(tick)
    return setup


def _height(flight, tick) -> float:
    return max((flight._height(v, s) for v, s in tick.states.items()
                if s.position is not None), default=math.nan)


def test_interrupt_during_ardupilot_takeoff_brakes_and_lands(tmp_path) -> None:
    setup = _interrupt_when(lambda f, t: f.phase == "takeoff" and _height(f, t) > 0.4)
    result, flight, log, _m, states = _fly(tmp_path, free_block(70), autopilot="ardupilot",
                                           setup=setup)
    assert result.stage == "takeoff", result.stage
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids)
    t_int = log.events_of("interrupt")[0].t
    for vid in flight.mission.vehicle_ids:
        assert _modes_after(log, vid, t_int) == [[17.0, 0.0], [9.0, 0.0]], vid  # BRAKE, LAND
        assert log.vehicles[vid].position[:, 2].max() > 0.3, vid  # it was in the air


def test_interrupt_during_transit_holds_and_lands(tmp_path) -> None:
    setup = _interrupt_when(lambda f, t: f.phase == "transit" and _height(f, t) > 0.5)
    result, flight, log, _m, states = _fly(tmp_path, free_block(70), setup=setup)
    assert result.stage == "takeoff", result.stage
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids)
    t_int = log.events_of("interrupt")[0].t
    for vid in flight.mission.vehicle_ids:
        assert _modes_after(log, vid, t_int) == [PX4_LOITER, PX4_LAND], vid
    assert log.mission_start is None


@pytest.mark.parametrize("autopilot, modes", [
    ("px4", [PX4_LOITER, PX4_LAND]),
    ("ardupilot", [[17.0, 0.0], [9.0, 0.0]]),  # BRAKE, LAND
])
def test_interrupt_mid_mission_holds_lands_and_reports_heights(tmp_path, autopilot,
                                                               modes) -> None:
    """The issue's case: the monitor watched the mission; the executor's own hold (PX4
    AUTO.LOITER, ArduPilot BRAKE) is not "out of offboard control"."""
    setup = _interrupt_when(lambda f, t: t.k is not None and t.k >= 60)  # t = 3 s
    result, flight, log, monitor, states = _fly(tmp_path, free_block(70), setup=setup,
                                                autopilot=autopilot)
    assert result.stage == "mission"
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids)
    kinds = [e.kind for e in log.events]
    assert kinds.index("interrupt") < kinds.index("hold") < kinds.index("land") \
        < kinds.index("landed")
    t_int = log.events_of("interrupt")[0].t
    for vid in flight.mission.vehicle_ids:
        assert _modes_after(log, vid, t_int) == modes, vid
        v = log.vehicles[vid]  # it did not fly the rest of the plan
        mission = np.array([p == "mission" for p in v.setpoint_phase])
        assert not np.any(v.setpoint_t[mission] > t_int + 0.5), vid  # it reacts within ticks
    # the monitor saw the executor's hold and land and did nothing about them
    assert not monitor.lost and not monitor.records
    # per-vehicle landing progress: heights going down, in the log
    progress = log.events_of("landing_progress")
    assert len(progress) >= 2
    for vid in flight.mission.vehicle_ids:
        heights = [e.fields["heights"][vid] for e in progress if vid in e.fields["heights"]]
        assert heights[0] > 0.5 and heights[-1] < heights[0], (vid, heights)



def test_the_mission_stops_at_the_interrupt_while_the_bring_down_is_slow(tmp_path) -> None:
    """Regression: on a loaded machine the main thread took its time to get from the
    interrupt to the hold, and uav3 was sent mission setpoints more than 0.5 s after it. The
    streamer itself stops every vehicle flying the mission at its next tick (brake rows); here
    the bring-down starts 2 s (vehicle time) after the interrupt."""
    interrupt = _interrupt_when(lambda f, t: t.k is not None and t.k >= 60)  # t = 3 s

    def setup(flight, monitor) -> None:
        interrupt(flight, monitor)
        real = flight.bringdown.safe

        def slow(reason: str) -> None:
            flight.clock.sleep(2.0)
            real(reason)

        flight.bringdown.safe = slow

    # the estimator's hover wander off: the hold brakes again from the estimate, which wanders
    # by up to ~0.3 m; what is checked here is where the streamer's own brake holds them
    result, flight, log, _monitor, states = _fly(tmp_path, free_block(70), setup=setup,
                                                 extra={"*": NO_WANDER})
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids)
    t_int = log.events_of("interrupt")[0].t
    t_hold = log.events_of("hold")[0].t
    assert t_hold > t_int + 1.5  # the bring-down was slow
    for vid in flight.mission.vehicle_ids:
        v = log.vehicles[vid]
        mission = np.array([p == "mission" for p in v.setpoint_phase])
        assert not np.any(v.setpoint_t[mission] > t_int + 0.5), vid
        # (the hold's own brake rows start at the streamer's next tick, whose time may be
        # up to a tick before the hold event's: the clock is capped at the next tick)
        braking = np.array([p == "hold" for p in v.setpoint_phase]) & \
            (v.setpoint_t > t_int) & (v.setpoint_t < t_hold - 2 * flight.ts)
        assert np.any(braking & (v.setpoint_t < t_int + 0.5)), vid  # braked at once
        # and stopped where it was until the hold, while the plan went on 0.7 m along x
        plan_x = flight.plan.trajectories[vid].sample(t_hold)[0][0] - \
            flight.plan.trajectories[vid].sample(t_int)[0][0]
        assert plan_x > 0.5, plan_x
        assert np.ptp(v.setpoint_p[braking][:, 0]) < 0.2, (vid, v.setpoint_p[braking][:, 0])


def test_no_task_is_served_after_the_interrupt(tmp_path, turbine_plan) -> None:
    """Regression (round 3): the paper plan interrupted 0.3 s into the mission; uav2, holding
    and landing next to T3, was reported "T3 done at t=2.30 s" by the monitor while it came
    down. Tasks are served by the mission, not by the landing: nothing after the interrupt."""
    setup = _interrupt_when(lambda f, t: t.k is not None and t.k >= 6)
    result, flight, log, monitor, states = _fly(tmp_path, free_block(70), setup=setup,
                                                plan=turbine_plan)
    assert result.stage == "mission"
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids)
    t_int = log.events_of("interrupt")[0].t
    late = [e.text for e in log.events_of("task_done") if e.t >= t_int]
    assert not late, late
    assert all(u.done_at is None or u.done_at < 0.5 for u in monitor.tracker.results()), \
        [(u.unit, u.done_at) for u in monitor.tracker.results()]

def test_interrupt_during_a_replan_is_not_spliced(tmp_path) -> None:
    """A push of 1.6 m makes the monitor replan uav2; the operator interrupts while the
    replanner computes: the result is not spliced, uav2 holds and lands with the others."""
    # the estimator's hover wander off: with it the arrival gate passes whenever the wandering
    # estimate happens to be within its tolerance, which moves mission time 0 on the push's
    # arming clock by up to a second (measured 7.5-8.3 s); without, it is fixed
    # arming clock (s), NED: 1.6 m west about 1 s into the mission. Measured 7.33-7.71 s from
    # arming to mission time 0 here, and later on a loaded machine (arming to the transit's
    # start took 0.35-0.64 s): 0.5 s after ARMING_TO_MISSION_NO_WANDER pushed uav2 during the
    # arrival gate once, which then waited for it, and the mission flew without a replan.
    # West, against the plan's move east from t = 2.5 s: pushed east, the plan came to meet
    # the drone and its deviation fell back below η before a replan was triggered
    push = f"--push={ARMING_TO_MISSION_NO_WANDER + 1.5:.2f},0,-1.6,0"
    started: dict[str, float] = {}

    def setup(flight, monitor) -> None:
        real = monitor.replanner.replan

        def replan(req):
            if "t" not in started:
                started["t"] = flight.clock.now()
                flight.interrupt()
                deadline = time.monotonic() + 10.0
                while flight.phase not in ("hold", "landing", "done") and \
                        time.monotonic() < deadline:
                    time.sleep(0.01)
            return real(req)

        monitor.replanner.replan = replan

    base = free_block(70)
    result, flight, log, monitor, states = _fly(
        tmp_path, base, setup=setup, extra={"uav2": [push], "*": NO_WANDER},
        mission=taskless(mission_on_ports(base)))
    armed = log.events_of("armed")
    assert "t" in started, ("no replan was triggered; arming was "
                            f"{-armed[0].t if armed else float('nan'):.2f} s before mission time 0")
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids)
    assert [r.result for r in monitor.records] in ([], ["aborted"]), monitor.records


def test_interrupt_during_the_final_landing_goes_on_landing(tmp_path) -> None:
    setup = _interrupt_when(lambda f, t: f.phase == "landing" and _height(f, t) < 0.8)
    result, flight, log, _m, states = _fly(tmp_path, free_block(70), setup=setup)
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids)
    t_int = log.events_of("interrupt")[0].t
    for vid in flight.mission.vehicle_ids:
        assert _modes_after(log, vid, t_int) == [], vid  # no hold in the middle of a landing
    assert not log.events_of("hold")


# ---- second and third interrupts, refusals -------------------------------------------------------


def test_second_interrupt_before_the_hold_lands_without_holding(tmp_path) -> None:
    """Two signals before the executor acted on the first (level 2 at once): LAND, no hold."""
    def setup(flight, monitor) -> None:
        def tick(t) -> None:
            if t.k is not None and t.k >= 60 and flight.interrupt_level == 0:
                flight.interrupt(2)
        flight.add_tick_callback(tick)

    result, flight, log, _m, states = _fly(tmp_path, free_block(70), setup=setup)
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids, level=2)
    t_int = log.events_of("interrupt")[0].t
    assert not log.events_of("hold")
    for vid in flight.mission.vehicle_ids:
        assert _modes_after(log, vid, t_int) == [PX4_LAND], vid


def test_second_interrupt_during_the_hold_lands_now(tmp_path) -> None:
    opts = FlightOptions(interrupt_hold=6.0)

    def setup(flight, monitor) -> None:
        def tick(t) -> None:
            if t.k is not None and t.k >= 60 and flight.interrupt_level == 0:
                flight.interrupt()

        def event(ev) -> None:
            if ev.kind == "hold":
                flight.interrupt()
        flight.add_tick_callback(tick)
        flight.add_event_callback(event)

    result, flight, log, _m, states = _fly(tmp_path, free_block(70), setup=setup, options=opts)
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids, level=2)
    t_hold = log.events_of("hold")[0].t
    t_land = log.events_of("land")[0].t
    assert t_land - t_hold < 0.5 * opts.interrupt_hold, (t_hold, t_land)


def test_third_interrupt_exits_naming_the_airborne_and_their_own_land_goes_on(tmp_path) -> None:
    def setup(flight, monitor) -> None:
        def tick(t) -> None:
            if t.k is not None and t.k >= 60 and flight.interrupt_level == 0:
                flight.interrupt(2)  # land now
            elif flight.interrupt_level == 2 and flight.phase == "landing" \
                    and _height(flight, t) > 0.5 and all(
                        s.mode == "AUTO.LAND" for s in t.states.values()):
                flight.interrupt()  # the 3rd: exit

        flight.add_tick_callback(tick)

    def wait_for_their_landing() -> None:
        time.sleep(8.0 / SPEEDUP + 4.0 / SPEEDUP)  # 1 m at 0.7 m/s, then COM_DISARM_LAND

    result, flight, log, _m, states = _fly(tmp_path, free_block(70), setup=setup,
                                           before_probe=wait_for_their_landing)
    assert result.interrupted == 3
    assert sorted(result.airborne) == flight.mission.vehicle_ids
    (ex,) = log.events_of("exit")
    assert all(vid in ex.text for vid in flight.mission.vehicle_ids)
    assert "failsafe" in ex.text
    # the executor left them in AUTO.LAND: their own landing went on to the ground
    for s in states.values():
        assert s.safe, s.describe()


def _refusing(times: int | None):
    """A setup making uav2's LAND command fail ``times`` times (None: always)."""
    def setup(flight, monitor) -> None:
        drv = flight.drivers["uav2"]
        real = drv.land
        count = {"n": 0}

        def land():
            count["n"] += 1
            if times is None or count["n"] <= times:
                raise CommandError("uav2", CommandResult(176, (), 4, 1, 0.0,
                                                         ["test: LAND denied"]), "mode AUTO.LAND")
            return real()

        drv.land = land

        def tick(t) -> None:
            if t.k is not None and t.k >= 60 and flight.interrupt_level == 0:
                flight.interrupt()
        flight.add_tick_callback(tick)
    return setup


def test_a_vehicle_refusing_land_is_retried(tmp_path) -> None:
    opts = FlightOptions(land_retry=0.5)
    result, flight, log, _m, states = _fly(tmp_path, free_block(70), setup=_refusing(2),
                                           options=opts)
    _check_down(result, flight, log, states, armed=flight.mission.vehicle_ids)
    retries = log.events_of("land_retry", "uav2")
    assert len(retries) == 2 and "LAND denied" in retries[0].text
    assert not log.events_of("land_refused")


def test_a_vehicle_that_never_lands_is_reported_by_name(tmp_path) -> None:
    opts = FlightOptions(land_retry=0.5, land_timeout=10.0)
    result, flight, log, _m, states = _fly(tmp_path, free_block(70), setup=_refusing(None),
                                           options=opts)
    assert result.interrupted == 1
    assert result.airborne == ["uav2"]
    (refused,) = log.events_of("land_refused", "uav2")
    assert "uav2: refused LAND 3 times" in refused.text and "AUTO.LOITER" in refused.text
    assert any("uav2" in e.text for e in log.events_of("not_landed"))
    assert states["uav2"].armed and not states["uav2"].on_ground  # the mock says so too
    for vid in ("uav1", "uav3"):
        assert states[vid].safe, states[vid].describe()


# ---- the real signal path ---------------------------------------------------------------------


@pytest.mark.parametrize("signed", [False, True])
def test_ctrl_c_in_a_dry_run_lands_every_mock(tmp_path, signed) -> None:
    """``executor dry-run`` in its own session, SIGINT to the whole process group (as a
    terminal's Ctrl-C) mid-mission: exit 130, every mock disarmed on the ground; unsigned and
    with every link signed (the mocks keyed too)."""
    plan = out_and_back_plan(mission_on_ports(free_block(70)))
    path = write_plan(plan, tmp_path / "plan.mcap")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    key_args: list[str] = []
    if signed:
        from vehicles.signing import write_key

        write_key(tmp_path / "fleet.key")
        key_args = ["--signing-key", str(tmp_path / "fleet.key")]
    proc = subprocess.Popen(
        [sys.executable, "-m", "executor", "dry-run", str(path), "--no-tui", "--speedup",
         str(SPEEDUP), "--log", str(tmp_path / "flight.mcap"), *key_args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        start_new_session=True, cwd=str(tmp_path))
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "mission clock started" in line:
                time.sleep(2.0 / SPEEDUP)
                os.killpg(proc.pid, signal.SIGINT)
                break
        out, _ = proc.communicate(timeout=60)
        lines.append(out)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = "".join(lines)
    assert proc.returncode == 130, text
    assert "operator interrupt 1" in text
    ends = [line for line in text.splitlines() if line.startswith("mock end state:")]
    assert len(ends) == 3 and all("disarmed, on ground" in e for e in ends), ends
    assert "Traceback" not in text
    assert "verdict: INTERRUPTED at t = " in " ".join(text.split())  # evaluated up to it
    if signed:
        assert "signed" in text


def test_a_signal_arriving_while_the_first_is_handled_counts_once_each() -> None:
    """Regression (round 3): two SIGINTs close together (``timeout`` forwarding one, the
    terminal another) ran the handler again before the first returned: "operator interrupt 1"
    twice, and the second left the level at 1. Each signal now raises the level by one, one
    event per level, and the level acted on never goes down."""
    plan = out_and_back_plan(taskless(mission_on_ports(free_block(70))))
    flight = Flight(plan)
    seen: list[int] = []
    record = flight._event

    def event(kind, text, **kw):  # the 2nd signal's handler runs inside the 1st's event
        ev = record(kind, text, **kw)
        if kind == "interrupt":
            seen.append(kw["interrupt"])
            if len(seen) == 1:
                flight.interrupt()
        return ev

    flight._event = event
    flight.interrupt()
    assert seen == [1, 2], seen
    assert flight.interrupt_level == 2
    flight.interrupt()
    assert seen == [1, 2, 3] and flight.interrupt_level == 3
    flight.interrupt()  # a 4th changes nothing
    assert seen == [1, 2, 3] and flight.interrupt_level == 3


def test_a_signal_arriving_while_the_main_thread_holds_a_lock_the_interrupt_takes() -> None:
    """Regression: the handler ran the interrupt itself, in the main thread between two of its
    bytecodes; when that thread held a lock the interrupt takes (here the event's, in a flight
    the lockstep clock's or the log queue's), the interrupt waited for its own thread for ever
    (``executor sitl`` hung this way on SIGTERM, inside ``Event.wait``). The handler now only
    queues the signal: the interrupt runs on a dispatcher thread once the lock is free."""
    script = textwrap.dedent("""
        import os, signal, threading, time
        from types import SimpleNamespace
        from executor.flight.interrupts import Interrupts

        held = threading.Lock()
        outcome = []

        def event(kind, text, **fields):
            if held.acquire(timeout=2.0):
                held.release()
                outcome.append(threading.current_thread().name)
            else:
                outcome.append("deadlocked")

        f = SimpleNamespace(options=SimpleNamespace(install_signal_handlers=True), log=None,
                            aborting=False, _event=event)
        interrupts = Interrupts(f)
        old = interrupts.install()
        with held:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        deadline = time.monotonic() + 10.0
        while interrupts.level < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        interrupts.restore(old)
        print(interrupts.level, outcome)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=60, cwd=str(Path(__file__).resolve().parents[2]))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1 ['interrupt-dispatch']", out.stdout + out.stderr
