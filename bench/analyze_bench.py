"""Speed of ``executor analyze`` (issue #7 goals): median wall time of ``analyze_file`` (plots
excluded) on flight logs of

- the wind-turbine mission: 3 drones, 13 s  (goal: well under 2 s);
- a long mission: 10 drones, 30 minutes    (goal: under 30 s).

The logs are synthesised with the real :class:`executor.flightlog.FlightLogWriter` at the
rates the mock autopilot streams (LOCAL_POSITION_NED + state at 30 Hz, ATTITUDE at 30 Hz,
HEARTBEAT at 1 Hz per vehicle), from the real plan file format, so the reader, the resampling and
the exact STL evaluation do the same work as on a flown log.

    python bench/analyze_bench.py [--runs 3] [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from executor.analysis import analyze_file  # noqa: E402
from executor.flightlog import FlightLogWriter  # noqa: E402
from planning.mission import builtin_scenario, load_mission, mission_from_dict, mission_to_dict  # noqa: E402,E501
from planning.trajectory import Plan, VehicleTrajectory  # noqa: E402
from vehicles.state import VehicleState  # noqa: E402

TELEMETRY_HZ = 30.0


def long_mission(drones: int, horizon: float):
    """The wind-turbine mission widened for ``drones`` drones over ``horizon`` seconds."""
    data = mission_to_dict(load_mission(builtin_scenario("wind_turbine")))
    data["name"] = "long_bench"
    data["world"]["workspace"] = {"min": [-40.0, -40.0, 0.0], "max": [40.0, 40.0, 20.0]}
    template = data["vehicles"][0]
    vehicles = []
    for i in range(drones):
        x, y = -30.0 + 6.0 * (i % 10), -30.0 - 0.0 + 6.0 * (i // 10)
        v = dict(template, id=f"uav{i + 1}", url=f"udpin://127.0.0.1:{14540 + i}",
                 start=[x, y, 1.0], home={"min": [x - 0.6, y - 0.6, 0.0],
                                          "max": [x + 0.6, y + 0.6, 2.0]},
                 capabilities=["zoom", "lidar"])
        vehicles.append(v)
    data["vehicles"] = vehicles
    data["timing"] = {"ts": 0.05, "horizon": horizon, "home_hold": 1.0}
    return mission_from_dict(data, "long_bench")


def circling_plan(mission) -> Plan:
    """Each drone flies slow circles of 1.5 m radius about a point near its home."""
    n = mission.timing.steps
    t = np.arange(n + 1) * mission.ts
    trajectories = {}
    for i, v in enumerate(mission.vehicles):
        c = np.asarray(v.start) + [0.0, 0.0, 1.0]
        w = 2 * math.pi / 20.0
        phase = w * t + i
        ramp = np.clip(np.minimum(t, t[-1] - t) / 5.0, 0.0, 1.0)
        p = c + np.column_stack([1.5 * ramp * np.cos(phase) - 1.5 * ramp,
                                 1.5 * ramp * np.sin(phase), np.zeros_like(t)])
        vel = np.gradient(p, mission.ts, axis=0)
        acc = np.gradient(vel, mission.ts, axis=0)
        trajectories[v.id] = VehicleTrajectory(v.id, t, p, vel, acc, phase + math.pi / 2)
    return Plan(mission=mission, trajectories=trajectories, feasible=True, version=1)


def write_log(plan: Plan, path: Path, seed: int = 0) -> int:
    """A flight log of ``plan`` flown with 5 cm noise; returns the number of messages."""
    rng = np.random.default_rng(seed)
    mission = plan.mission
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    writer = FlightLogWriter(path)
    writer.meta(mission=mission.name, vehicles=mission.vehicle_ids, ts=mission.ts, speedup=1.0,
                plan="bench")
    writer.plan(plan)
    writer.event("mission_start", "mission clock started", t_mission=0.0, clock_offset=0.0)
    dt = 1.0 / TELEMETRY_HZ
    times = np.arange(0.0, mission.horizon + 1e-9, dt)
    count = 0
    for vid, traj in plan.trajectories.items():
        p = np.column_stack([np.interp(times, traj.t, traj.p[:, j]) for j in range(3)])
        v = np.column_stack([np.interp(times, traj.t, traj.v[:, j]) for j in range(3)])
        p += rng.normal(0.0, 0.05, p.shape)
        for k, t in enumerate(times):
            x, y, z = p[k]
            vx, vy, vz = v[k]
            lpn = mav.local_position_ned_encode(int(t * 1000), y, x, -z, vy, vx, -vz)
            att = mav.attitude_encode(int(t * 1000), 0.0, 0.0, 0.3, 0.0, 0.0, 0.0)
            writer.telemetry(vid, lpn, t)
            writer.telemetry(vid, att, t)
            state = VehicleState(vid, position=p[k].copy(), velocity=v[k].copy(),
                                 position_time=t, mode="OFFBOARD", armed=True, offboard=True)
            writer.state(vid, state, t)
            count += 3
            if k % int(TELEMETRY_HZ) == 0:
                writer.telemetry(vid, mav.heartbeat_encode(2, 12, 157, 6 << 16, 4), t)
                count += 1
    writer.close()
    return count


def bench(name: str, mission, runs: int) -> None:
    plan = circling_plan(mission)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "flight.mcap"
        t0 = time.perf_counter()
        count = write_log(plan, path)
        t_write = time.perf_counter() - t0
        size = path.stat().st_size / 1e6
        times = []
        for _ in range(runs):
            t0 = time.perf_counter()
            analysis = analyze_file(path)
            times.append(time.perf_counter() - t0)
        print(f"{name}: {len(mission.vehicles)} drones, {mission.horizon:g} s, {count} messages, "
              f"{size:.1f} MB (written in {t_write:.1f} s); analyze median "
              f"{statistics.median(times):.2f} s (min {min(times):.2f}, runs {runs}); "
              f"ρ = {analysis.robustness:+.3f}, truncated={analysis.truncated}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="10 drones x 3 minutes, not 30")
    args = parser.parse_args()
    turbine = load_mission(builtin_scenario("wind_turbine"))
    bench("wind turbine", turbine, args.runs)
    bench("long", long_mission(10, 180.0 if args.quick else 1800.0), args.runs)


if __name__ == "__main__":
    main()
