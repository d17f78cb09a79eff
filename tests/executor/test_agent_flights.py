"""Onboard agents flying against mocks: a ground station SIGKILLed mid-mission, a forced
conflict, and the demo plan flown by agents (``executor dry-run --agents``).

Each test starts its own mocks (free ports from tests/ports.py), one ``executor agent`` process
per vehicle and the agent-mode ground station, all on a loopback bus rendezvous on a free port;
every end state is asked of the mock's own telemetry (:mod:`executor.flight.endstate`)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fly_support import end_states, mission_on_ports, out_and_back_plan, start_mocks, taskless
from ports import free_block, free_port

from executor.agent.launch import AgentProcesses, AgentSpec
from executor.bus.names import new_session_id
from executor.log.flightlog import read_flight_log
from planning.plan_io import write_plan

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 2.0


def _policy(plan, policy: str, timeout: float = 2.0):
    m = plan.mission
    safety = m.safety.model_copy(update={"on_ground_link_loss": policy,
                                         "ground_link_timeout": timeout})
    plan.mission = m.model_copy(update={"safety": safety})
    return plan


class Lines:
    """A process's output, read on a thread; :meth:`wait_for` a line containing some text."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._cv = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            with self._cv:
                self.lines.append(raw.decode(errors="replace"))
                self._cv.notify_all()

    def wait_for(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cv:
            while not any(text in line for line in self.lines):
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    return any(text in line for line in self.lines)
                self._cv.wait(min(left, 0.5))
        return True

    @property
    def text(self) -> str:
        with self._cv:
            return "".join(self.lines)


def ground_station(plan_path: Path, session: str, endpoint: str, log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), COLUMNS="200")
    cmd = [sys.executable, "-m", "executor", "fly", str(plan_path), "--agents", "--session",
           session, "--bus", endpoint, "--no-tui", "--no-monitor", "--log", str(log),
           "--speedup", f"{SPEEDUP:g}"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)


def fly_agents(tmp: Path, plan, *, kill_after: float | None = None,
               extra: dict | None = None, timeout: float = 150.0,
               agent_extra: dict | None = None, watch=None) -> dict:
    """Mocks, agents and a ground-station process for ``plan``; with ``kill_after`` the
    ground station is SIGKILLed that many wall seconds after it announced the mission start;
    ``agent_extra``: more ``executor agent`` arguments per vehicle; ``watch(endpoint,
    session)`` is started once the agents are (it returns what stops it).
    Returns the agents' exit codes, logs, the mocks' end states and the station's output."""
    plan_path = write_plan(plan, tmp / "plan.mcap")
    fleet, specs = start_mocks(plan, SPEEDUP, tmp, extra=extra)
    session = new_session_id()
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    agent_specs = [AgentSpec(s.vehicle_id, s.url, tmp / f"agent-{s.vehicle_id}.mcap",
                             list((agent_extra or {}).get(s.vehicle_id, []))) for s in specs]
    agents = AgentProcesses(agent_specs, plan_path, session, endpoint, SPEEDUP, output_dir=tmp)
    gs = None
    stop_watch = None
    try:
        gs = ground_station(plan_path, session, endpoint, tmp / "ground.mcap")
        out = Lines(gs)
        agents.start()
        if watch is not None:
            stop_watch = watch(endpoint, session)
        if kill_after is not None:
            assert out.wait_for("mission clock announced", 120.0), out.text
            time.sleep(kill_after)
            gs.send_signal(signal.SIGKILL)
        codes = agents.wait(timeout)
        gs_code = gs.wait(timeout=30.0)
        states = end_states(plan, urls={s.vehicle_id: s.url for s in specs})
    finally:
        if stop_watch is not None:
            stop_watch()
        if gs is not None and gs.poll() is None:
            gs.kill()
        agents.stop()
        fleet.stop()
    return {"codes": codes, "ground": gs_code, "ground_out": out.text, "states": states,
            "logs": {s.vehicle: read_flight_log(s.log) for s in agent_specs},
            "agent_out": {s.vehicle: agents.output(s.vehicle) for s in agent_specs}}


def _describe(run: dict) -> str:
    return run["ground_out"][-3000:] + "".join(
        f"\n--- {v}\n{t[-1500:]}" for v, t in run["agent_out"].items())


@pytest.mark.slow
def test_ground_station_killed_mid_mission_every_agent_lands_per_policy(tmp_path: Path) -> None:
    """SIGKILL the ground station 1.5 s into the mission: each agent, with no heartbeat for
    the mission's ground_link_timeout, applies on_ground_link_loss = land; every mock ends
    disarmed on the ground by its own telemetry; every agent's log is readable and says so."""
    plan = _policy(out_and_back_plan(taskless(mission_on_ports(free_block(3)))), "land")
    run = fly_agents(tmp_path, plan, kill_after=1.5)
    assert run["ground"] == -signal.SIGKILL, _describe(run)
    for vid, state in run["states"].items():
        assert state.safe, f"{vid}: {state.describe()}\n{_describe(run)}"
    for vid, log in run["logs"].items():
        lost = log.events_of("ground_link_lost")
        assert lost and lost[0].fields["policy"] == "land", _describe(run)
        assert log.events_of("mission_start"), vid
        # it landed because of the loss: long before its trajectory's end (t = T_N)
        down = log.events_of("touchdown") or log.events_of("disarmed")
        assert down and down[0].t < plan.mission.horizon, (vid, [e.kind for e in log.events])
        assert lost[0].t < down[0].t
        assert len(log.vehicles[vid].t) > 100  # its own telemetry, in its own log
    assert all(code == 1 for code in run["codes"].values()), run["codes"]  # interrupted


def _distance(logs: dict, a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
    va, vb = logs[a].vehicles[a], logs[b].vehicles[b]
    t = va.t[(va.t >= 0) & (va.t <= vb.t.max())]
    pb = np.column_stack([np.interp(t, vb.t, vb.position[:, j]) for j in range(3)])
    pa = np.column_stack([np.interp(t, va.t, va.position[:, j]) for j in range(3)])
    return t, np.linalg.norm(pa - pb, axis=1)


class Shove:
    """A shove placed by the pushed vehicle's own telemetry: its agent's status on the bus
    (mission time of its own position sample) says when the mission is ``at`` s in; then
    ArduPilot SITL's own shove (``SIM_SHOVE_X/Y`` in the body frame, turned by the heading
    the same status gives, for ``SIM_SHOVE_TIME``) is set through the agent's GCS forwarder
    (``--gcs udpout://… --gcs-control``: the parameter sets are routed to the vehicle).
    Placed this way it cannot miss the mission on a loaded machine, as a shove on the
    mock's arming clock could."""

    def __init__(self, mission, vehicle: str, at: float, enu: tuple[float, float],
                 duration: float) -> None:
        from pymavlink import mavutil

        self.mission, self.vehicle, self.at = mission, vehicle, at
        self.enu, self.duration = enu, duration
        self.port = free_port(socket.SOCK_DGRAM)
        self.gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}",
                                              source_system=250)
        self.sysid = mission.vehicle(vehicle).sysid
        self.sent_at: float | None = None  # the status's mission time when it was set
        self.confirmed = False
        self._fire = threading.Event()
        self._yaw = 0.0
        self._stop = threading.Event()

    def agent_args(self) -> list[str]:
        return ["--gcs", f"udpout://127.0.0.1:{self.port}", "--gcs-control"]

    def __call__(self, endpoint: str, session: str):
        from executor.bus.bus import Bus

        bus = Bus.open(self.mission.name, rendezvous=endpoint, session_id=session,
                       station="test-shove")

        def on_status(st) -> None:
            if st.t_mission is not None and st.t_mission >= self.at and self.sent_at is None:
                self.sent_at, self._yaw = float(st.t_mission), float(st.yaw or 0.0)
                self._fire.set()

        bus.subscribe_status(on_status, vehicle=self.vehicle, session=session)
        th = threading.Thread(target=self._run, daemon=True)
        th.start()

        def stop() -> None:
            self._stop.set()
            self._fire.set()
            th.join(timeout=10.0)
            bus.close()
            self.gcs.close()
        return stop

    def _run(self) -> None:
        """The GCS: heartbeats (the forwarder takes a GCS that says who it is), then the shove."""
        from pymavlink import mavutil

        mav = self.gcs.mav
        while not self._fire.wait(0.5):
            mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                               mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            while self.gcs.recv_msg() is not None:  # the forwarded stream: drained
                pass
        if self._stop.is_set():
            return
        # NED heading ψ = π/2 − yaw (ENU); body (x, y) so that R(ψ)·(x, y) = (north, east)
        psi = math.pi / 2 - self._yaw
        east, north = self.enu
        x = north * math.cos(psi) + east * math.sin(psi)
        y = -north * math.sin(psi) + east * math.cos(psi)
        real32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        for name, value in (("SIM_SHOVE_X", x), ("SIM_SHOVE_Y", y),
                            ("SIM_SHOVE_TIME", 1000.0 * self.duration)):
            mav.param_set_send(self.sysid, 1, name.encode(), float(value), real32)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not self.confirmed:
            m = self.gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and m.param_id == "SIM_SHOVE_TIME":
                self.confirmed = True


@pytest.mark.slow
def test_forced_conflict_makes_the_threatened_agent_hold_before_separation_is_broken(
        tmp_path: Path) -> None:
    """uav1 hovers 1.8 m west of uav2; a shove pushes uav1 east, towards uav2, 3 s into the
    mission by uav1's own telemetry (:class:`Shove`). uav2's agent, predicting uav1 at
    constant velocity, holds (event ``separation_hold``, also on the bus) while the distance
    is still above Γ_dis, and resumes when the conflict clears."""
    starts = [(-0.9, 2.2, 1.0), (0.9, 2.2, 1.0), (0.0, -2.0, 1.0)]
    mission = taskless(mission_on_ports(free_block(3), ["ardupilot", "px4", "px4"],
                                        starts=starts))
    plan = out_and_back_plan(mission, dx=0.0)
    shove = Shove(mission, "uav1", at=3.0, enu=(9.0, 0.0), duration=1.5)
    run = fly_agents(tmp_path, plan, agent_extra={"uav1": shove.agent_args()}, watch=shove)
    assert shove.sent_at is not None and shove.confirmed, (shove.sent_at, _describe(run))
    logs = run["logs"]
    gamma = plan.mission.safety.separation
    holds = logs["uav2"].events_of("separation_hold")
    assert holds, _describe(run)
    hold = holds[0]
    assert hold.fields["neighbour"] == "uav1"
    assert hold.t >= shove.sent_at  # the shove, not something before it, made it hold
    assert hold.fields["distance"] >= gamma  # the distance when it decided: not yet broken
    t, d = _distance(logs, "uav1", "uav2")
    broken = t[d < gamma]
    assert len(broken) == 0 or hold.t < broken[0], (hold.t, broken[:3])
    assert logs["uav2"].events_of("separation_resume"), [e.kind for e in logs["uav2"].events]
    # the parameter sets went through uav1's agent (its GCS forwarder), not around it
    routed = [e for e in logs["uav1"].events_of("gcs_routed")
              if e.fields.get("message") == "PARAM_SET"]
    assert routed, [e.text for e in logs["uav1"].events if e.kind.startswith("gcs")][:10]
    for vid, state in run["states"].items():
        assert state.safe, f"{vid}: {state.describe()}"
    assert math.isfinite(hold.t)


@pytest.mark.slow
def test_dry_run_with_agents_flies_the_demo_plan_with_the_same_verdict(
        tmp_path: Path, turbine_plan, capsys) -> None:
    """``executor dry-run --agents`` of the built-in plan (satisfied without agents, as
    tests/executor/test_fly_cli.py flies it): one mock and one agent per vehicle, the
    monitor on the ground station; the same verdict, SATISFIED, unless the loaded machine
    made the mocks slip (then the output says so and the verdict is not a measurement)."""
    from executor.analysis.analysis import analyze_file
    from executor.cli.main import main

    path = write_plan(turbine_plan, tmp_path / "plan.mcap")
    log = tmp_path / "flight.mcap"
    code = main(["dry-run", str(path), "--agents", "--speedup", str(SPEEDUP), "--no-tui",
                 "--log", str(log), "--base-port", str(free_block(3))])
    out = " ".join(capsys.readouterr().out.split())
    slipped = "the simulation slipped" in out
    assert code == (1 if slipped else 0), out[-4000:]
    if not slipped:
        assert "verdict: SATISFIED" in out, out[-4000:]
    for vid in turbine_plan.mission.vehicle_ids:
        agent_log = read_flight_log(tmp_path / f"flight-agent-{vid}.mcap")
        assert agent_log.events_of("mission_start") and not agent_log.truncated
        assert agent_log.events_of("clock_skew")
        analyze_file(tmp_path / f"flight-agent-{vid}.mcap")  # judged on its own part
    assert "mock end state" in out and "not disarmed" not in out


@pytest.mark.slow
def test_restarted_ground_station_takes_the_holding_agents_back(tmp_path: Path) -> None:
    """on_ground_link_loss = hold: the ground station SIGKILLed 1.5 s into a 40 s mission,
    every agent holds where it is; a new ground station with the same session takes the mission
    over from the agents' statuses (no agent restarted), they rejoin their plans, fly them to
    the end and land in their home boxes."""
    m = taskless(mission_on_ports(free_block(3)))
    m = m.model_copy(update={"timing": m.timing.model_copy(update={"horizon": 40.0})})
    plan = _policy(out_and_back_plan(m), "hold")
    plan_path = write_plan(plan, tmp_path / "plan.mcap")
    fleet, specs = start_mocks(plan, SPEEDUP, tmp_path)
    session = new_session_id()
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    agent_specs = [AgentSpec(s.vehicle_id, s.url, tmp_path / f"agent-{s.vehicle_id}.mcap")
                   for s in specs]
    agents = AgentProcesses(agent_specs, plan_path, session, endpoint, SPEEDUP,
                            output_dir=tmp_path)
    first = second = None
    try:
        first = ground_station(plan_path, session, endpoint, tmp_path / "ground1.mcap")
        out1 = Lines(first)
        agents.start()
        assert out1.wait_for("mission clock announced", 120.0), out1.text
        time.sleep(1.5)
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10.0)
        # started at once: its start-up (seconds on a loaded machine) is longer than the
        # agents' ground_link_timeout / K, so every agent holds before it is back
        second = ground_station(plan_path, session, endpoint, tmp_path / "ground2.mcap")
        out2 = Lines(second)
        codes = agents.wait(150.0)
        second.wait(timeout=60.0)
        states = end_states(plan, urls={s.vehicle_id: s.url for s in specs})
    finally:
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
        agents.stop()
        fleet.stop()
    text = out2.text
    assert "taken over from the agents" in text, text[-3000:]
    for vid, state in states.items():
        assert state.safe, f"{vid}: {state.describe()}"
    for spec in agent_specs:
        log = read_flight_log(spec.log)
        kinds = [e.kind for e in log.events]
        lost = log.events_of("ground_link_lost")
        assert lost and lost[0].fields["policy"] == "hold", kinds
        held = [e for e in log.events_of("separation_hold") if e.fields.get("reason")]
        assert held and held[0].fields["reason"] == "ground link", kinds
        back = log.events_of("ground_link_restored")
        assert back and back[0].t > lost[0].t, kinds
        resumed = [e for e in log.events_of("separation_resume")
                   if e.t >= back[0].t and e.fields.get("held_for") == "ground link"]
        assert resumed, kinds
        assert log.events_of("mission_end") and not log.events_of("interrupt"), kinds
    assert all(code == 0 for code in codes.values()), (codes, text[-2000:])
