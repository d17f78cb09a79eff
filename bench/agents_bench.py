"""Onboard agents at scale on this machine: N mocks + N agents + an agent-mode ground station.

    python bench/agents_bench.py --counts 3,6,10 [--speedup 1] [--monitor]

For each N: a taskless mission of N PX4-mock vehicles hovering 2 m apart (a grid inside the
wind-turbine workspace), one ``sitl_mock`` and one ``executor agent`` process per vehicle, the
ground station in this process (no monitor unless ``--monitor``: the replanner's solvers for
N vehicles would dominate the CPU), everything on a loopback bus rendezvous. Each agent streams
its setpoints at 1/Ts = 20 Hz (vehicle time) and publishes its status at 20 Hz; every agent
watches every other's statuses for separation.

Printed per N: bus messages/s and bytes/s (all streams, seen by an observer peer in this
process over the mission), the status latency between agents (publish to the neighbour's
receipt, p50 / p99 over all agents, from their ``status_latency`` events), CPU seconds per
wall second of the mocks, the agents and the ground station (from /proc), the 1-minute load
average before and after, whether a mock slipped (then the figures are not those of a
real-time run) and each agent's exit code. Timings are printed, never asserted.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from executor.agent.ground import GroundOptions, GroundStation  # noqa: E402
from executor.agent.launch import AgentProcesses, AgentSpec  # noqa: E402
from executor.agent.station import slipped_agents  # noqa: E402
from executor.bus.bus import Bus  # noqa: E402
from executor.bus.names import new_session_id  # noqa: E402
from executor.cli.commands.dry_run import (  # noqa: E402
    MockFleetProcesses,
    choose_ports,
    mock_specs,
)
from executor.log.flightlog import read_flight_log  # noqa: E402
from planning.mission import builtin_scenario, load_mission  # noqa: E402
from planning.plan_io import write_plan  # noqa: E402
from planning.trajectory import Plan, VehicleTrajectory  # noqa: E402


def free_tcp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def grid_plan(n: int, base_port: int, horizon: float = 10.0) -> Plan:
    """N vehicles hovering 1 m up on a 2 m grid, each in its own 1.2 m home box."""
    m = load_mission(builtin_scenario("wind_turbine"))
    m = m.model_copy(update={"targets": (), "blades": (), "obstacles": (),
                             "timing": m.timing.model_copy(update={"horizon": horizon})})
    template = m.vehicles[0]
    cols = 4
    vehicles, trajectories = [], {}
    n_t = int(round(horizon / m.ts)) + 1
    t = np.arange(n_t) * m.ts
    for i in range(n):
        x = -3.0 + 2.0 * (i % cols)
        y = -2.5 + 2.0 * (i // cols)
        vid = f"d{i + 1}"
        home = template.home.model_copy(update={"min": (x - 0.6, y - 0.6, 0.0),
                                                "max": (x + 0.6, y + 0.6, 2.0)})
        vehicles.append(template.model_copy(update={
            "id": vid, "url": f"udpin://127.0.0.1:{base_port + i}", "sysid": i + 1,
            "start": (x, y, 1.0), "home": home}))
        p = np.tile([x, y, 1.0], (n_t, 1))
        trajectories[vid] = VehicleTrajectory(vid, t, p, np.zeros_like(p), np.zeros_like(p),
                                              np.zeros(n_t))
    mission = m.model_copy(update={"vehicles": tuple(vehicles)})
    return Plan(mission=mission, trajectories=trajectories, feasible=True)


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process and its reaped children, s (/proc/PID/stat)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    ticks = os.sysconf("SC_CLK_TCK")
    return sum(int(fields[i]) for i in (11, 12)) / ticks


class Observer:
    """Counts every bus message (all streams) while ``counting``."""

    def __init__(self, bus: Bus) -> None:
        self.messages = 0
        self.bytes = 0
        self.counting = False
        self._lock = threading.Lock()
        bus.subscribe_raw(self._on)

    def _on(self, key: str, text: str) -> None:
        if self.counting:
            with self._lock:
                self.messages += 1
                self.bytes += len(text.encode())


def run_one(n: int, speedup: float, monitor: bool, tmp: Path) -> dict:
    plan = grid_plan(n, 14540)
    ports, _note = choose_ports(plan, None)  # free ones if those are taken
    plan_path = write_plan(plan, tmp / f"plan-{n}.mcap")
    specs = mock_specs(plan, speedup, ports=ports)
    fleet = MockFleetProcesses(specs)
    session = new_session_id()
    endpoint = f"tcp/127.0.0.1:{free_tcp()}"
    agent_specs = [AgentSpec(s.vehicle_id, s.url, tmp / f"agent-{n}-{s.vehicle_id}.mcap")
                   for s in specs]
    agents = AgentProcesses(agent_specs, plan_path, session, endpoint, speedup,
                            output_dir=tmp)
    load0 = os.getloadavg()[0]
    bus = Bus.open(plan.mission.name, rendezvous=endpoint, session_id=session)
    observer_bus = Bus.open(plan.mission.name, rendezvous=endpoint, session_id="observer")
    observer = Observer(observer_bus)
    gs = GroundStation(plan, bus, log_path=tmp / f"ground-{n}.mcap",
                       options=GroundOptions(speedup=speedup))
    mon = None
    if monitor:
        from executor.monitor.monitor import attach

        mon = attach(gs, plan, bus)
    fleet.start()
    agents.start()
    window: dict[str, float] = {}

    stop = threading.Event()

    def cpu_now() -> dict[str, float]:
        """CPU seconds so far of the mocks, the agents and this process (the station)."""
        return {"mocks": sum(cpu_seconds(p.pid) for p in fleet.fleet.procs),
                "agents": sum(cpu_seconds(p) for p in agents.pids().values()),
                "ground": time.process_time()}

    def watch() -> None:  # the counting window: the mission
        while not np.isfinite(gs.mission_time()) or gs.mission_time() < 0:
            if stop.wait(0.01):
                return
        observer.counting = True
        window["t0"] = time.monotonic()
        window.update({f"cpu0_{k}": v for k, v in cpu_now().items()})
        while gs.mission_time() < plan.mission.horizon:
            if stop.wait(0.01):
                return
        observer.counting = False
        window["t1"] = time.monotonic()
        window.update({f"cpu1_{k}": v for k, v in cpu_now().items()})

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    try:
        result = gs.run()
    finally:
        if mon is not None:
            mon.close()
        gs.close()
        codes = agents.wait(60.0)
        agents.stop()
        fleet.stop()
        bus.close()
        observer_bus.close()
        stop.set()
    load1 = os.getloadavg()[0]
    th.join(timeout=1.0)
    span = window.get("t1", np.nan) - window.get("t0", np.nan)
    p50s, p99s = [], []
    for s in agent_specs:
        try:
            log = read_flight_log(s.log)
        except OSError:
            continue
        for e in log.events_of("status_latency"):
            if 0.0 <= e.t <= plan.mission.horizon + 3.0:
                p50s.append(e.fields["p50_s"])
                p99s.append(e.fields["p99_s"])
    cpu = {k: (window.get(f"cpu1_{k}", np.nan) - window.get(f"cpu0_{k}", np.nan)) / span
           for k in ("mocks", "agents", "ground")}
    return {"n": n, "ok": result.ok, "stage": result.stage, "span": span,
            "msgs": observer.messages / span, "bytes": observer.bytes / span,
            "p50": statistics.median(p50s) if p50s else np.nan,
            "p99": max(p99s) if p99s else np.nan, "cpu": cpu, "load": (load0, load1),
            "slipped": slipped_agents(agent_specs), "codes": codes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", default="3,6,10", help="fleet sizes (default 3,6,10)")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--monitor", action="store_true", help="attach the monitor (replanning)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="agents-bench-") as d:
        for n in (int(x) for x in a.counts.split(",")):
            r = run_one(n, a.speedup, a.monitor, Path(d))
            cpu = r["cpu"]
            print(f"N={r['n']:2d}: {r['msgs']:7.0f} msg/s {r['bytes'] / 1e3:8.1f} kB/s on the bus"
                  f" | status latency between agents p50 {r['p50'] * 1e3:6.1f} ms, p99 "
                  f"{r['p99'] * 1e3:6.1f} ms | CPU (cores) mocks {cpu['mocks']:.2f}, agents "
                  f"{cpu['agents']:.2f}, ground {cpu['ground']:.2f} | load avg "
                  f"{r['load'][0]:.1f} -> {r['load'][1]:.1f} | {r['stage']}"
                  f"{' OK' if r['ok'] else ' NOT OK'}; agents exit "
                  f"{sorted(set(r['codes'].values()), key=str)}"
                  + (f" | SLIPPED: {'; '.join(r['slipped'])[:200]}" if r["slipped"] else ""),
                  flush=True)


if __name__ == "__main__":
    main()
