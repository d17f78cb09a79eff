"""Speed of ``executor analyze`` and cost of the live view.

Analyze (issue #7 goals): median wall time of ``analyze_file`` (plots excluded) on flight logs of

- the wind-turbine mission: 3 drones, 13 s  (goal: well under 2 s);
- a long mission: 10 drones, 30 minutes    (goal: under 30 s).

The logs are synthesised with the real :class:`executor.log.flightlog.FlightLogWriter` at the
rates the mock autopilot streams (LOCAL_POSITION_NED + state at 30 Hz, ATTITUDE at 30 Hz,
HEARTBEAT at 1 Hz per vehicle) plus the setpoints at 1/Ts (11 NED values, with the yaw rate)
and the drag feed-forward estimate at 1 Hz, from the real plan file format, so
the reader, the resampling, the exact and smooth STL evaluation, the tracking / lag / heading
metrics do the same work as on a flown log.

Live view (``--live``): the CPU time of :meth:`executor.live.view.FlightView.on_tick` per tick
(the work on the flight's hook thread: tracking, trails, tasks, robustness so far, the mirrors
encoded for a connected client) on synthetic ticks of both missions; and a real flight of the
wind-turbine plan on three mocks (speedup 1), without and with the live view and a Foxglove
client subscribed to everything, comparing the streamer's wake-up lateness after each tick's
deadline (p50 / p99 / max, ms) and its late ticks.

    python bench/analyze_bench.py [--runs 3] [--quick] [--live]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from executor.analysis.analysis import analyze_file  # noqa: E402
from executor.log.flightlog import FlightLogWriter, drag_payload  # noqa: E402
from planning.mission import builtin_scenario, load_mission, mission_from_dict, mission_to_dict  # noqa: E402,E501
from planning.trajectory import Plan, VehicleTrajectory  # noqa: E402
from vehicles.drag import DragEstimate  # noqa: E402
from vehicles.state import VehicleState  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1] / "tests"))
from ports import free_block  # noqa: E402  (the tests' one free-port helper)

TELEMETRY_HZ = 30.0
#: the mock's PX4 port layout: vehicle i sends to ``base + i`` and binds ``base + PX4_BANK + i``
PX4_BANK = 40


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
        yaw_rate = np.gradient(np.unwrap(traj.yaw), mission.ts)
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
            if k % 3 == 0:  # setpoints at 1/Ts = 20 Hz (telemetry at 30 Hz)
                tk = round(t / mission.ts) * mission.ts
                j = min(int(round(tk / mission.ts)), len(traj.t) - 1)
                enu = np.concatenate([traj.p[j], traj.v[j], traj.a[j], [traj.yaw[j]],
                                      [yaw_rate[j]]])
                writer.setpoint(vid, j, tk, "mission", enu, enu)
                count += 1
            if k % int(TELEMETRY_HZ) == 0:
                writer.telemetry(vid, mav.heartbeat_encode(2, 12, 157, 6 << 16, 4), t)
                writer.write_json(f"/vehicles/{vid}/drag", "stlfleet.DragEstimate",
                                  drag_payload(t, DragEstimate(1.0, 0.02, k)))
                count += 2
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


def synthetic_ticks(plan: Plan, noise: float = 0.05, seed: int = 1):
    """Ticks of a flight of ``plan`` (states 0.1 s behind the setpoints, 5 cm noise)."""
    from executor.flight.flight import Tick
    from vehicles.state import Attitude

    rng = np.random.default_rng(seed)
    ts = plan.mission.ts
    n = plan.mission.timing.steps
    active = frozenset(plan.trajectories)
    for k in range(n + 40):
        t = k * ts
        states, setpoints = {}, {}
        for vid, tr in plan.trajectories.items():
            kk, ks = min(k, n), min(max(k - 2, 0), n)
            states[vid] = VehicleState(vid, position=tr.p[ks] + rng.normal(0, noise, 3),
                                       velocity=tr.v[ks], position_time=100.0 + t,
                                       attitude=Attitude(yaw=float(tr.yaw[ks])),
                                       mode="OFFBOARD", armed=True)
            setpoints[vid] = np.concatenate([tr.p[kk], tr.v[kk], tr.a[kk], [tr.yaw[kk]]])
        yield Tick(j=k, k=k, t=t, clock=100.0 + t, states=states, setpoints=setpoints,
                   active=active)


def bench_view(name: str, plan: Plan) -> None:
    """Per-tick CPU of the live view on synthetic ticks (log sink + a client for every mirror)."""
    from executor.live import LogSink
    from executor.live.view import FlightView

    class Discard:
        def write_json(self, *a: object) -> None: ...

        def write_proto(self, *a: object) -> None: ...

    def encode(rec) -> None:  # what the server does for a subscribed channel
        from executor.log.flightlog import json_bytes

        json_bytes(rec.payload) if rec.is_json else rec.payload.SerializeToString()

    drag = {vid: DragEstimate(1.0, 0.02, 10) for vid in plan.trajectories}
    view = FlightView(plan, [LogSink(Discard()), encode], wants=lambda topic: True,
                      drag_of=lambda: drag)
    view.record_timing = True
    for tick in synthetic_ticks(plan):
        view.on_tick(tick)
    us = np.array(view.tick_seconds) * 1e6
    print(f"live view, {name}: {len(plan.trajectories)} drones, {len(us)} ticks: per-tick CPU "
          f"median {np.median(us):.0f} µs, p99 {np.percentile(us, 99):.0f} µs, max "
          f"{us.max():.0f} µs (Ts = {plan.mission.ts * 1e3:.0f} ms)")


def bench_live_flight() -> None:
    """The streamer's wake-up lateness on a real mock flight, without and with the live view."""
    import dataclasses

    from executor.cli.commands.dry_run import MockFleetProcesses, mock_specs
    from executor.flight.flight import Flight, FlightOptions
    from executor.live import attach
    from executor.live.server import FoxgloveServer
    from planning.optimizer import plan_mission

    turbine = load_mission(builtin_scenario("wind_turbine"))
    base = plan_mission(turbine)
    for with_live in (False, True):
        port = free_block(2, PX4_BANK)
        vehicles = tuple(v.model_copy(update={"url": f"udpin://127.0.0.1:{port + i}"})
                         for i, v in enumerate(turbine.vehicles))
        plan = dataclasses.replace(base, mission=turbine.model_copy(
            update={"vehicles": vehicles}))
        with tempfile.TemporaryDirectory() as tmp, MockFleetProcesses(mock_specs(plan, 1.0)):
            flight = Flight(plan, options=FlightOptions(record_timing=True),
                            log_path=Path(tmp) / "flight.mcap")
            live = client = None
            if with_live:
                server = FoxgloveServer("127.0.0.1", 0)
                live = attach(flight, plan, server=server)
                live.view.record_timing = True
                client = _Subscriber(server.url)
            try:
                result = flight.run()
            finally:
                if client is not None:
                    client.stop()
                if live is not None:
                    live.close()
        wake = np.array(flight.streamer.timing)[:, 0] * 1e3
        extra = ""
        if live is not None:
            us = np.array(live.view.tick_seconds) * 1e6
            extra = (f"; view per tick median {np.median(us):.0f} µs, p99 "
                     f"{np.percentile(us, 99):.0f} µs; client got {client.count} messages")
        print(f"flight {'with' if with_live else 'without'} live view ({result.stage}): "
              f"streamer wake-up p50 {np.percentile(wake, 50):.2f} ms, p99 "
              f"{np.percentile(wake, 99):.2f} ms, max {wake.max():.2f} ms, late ticks "
              f"{flight.streamer.late} of {len(wake)}{extra}", flush=True)


class _Subscriber:
    """A Foxglove WebSocket client subscribed to every channel (counts what it receives)."""

    def __init__(self, url: str) -> None:
        import threading

        self.url, self.count = url, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import asyncio
        import json

        import websockets

        async def main() -> None:
            async with websockets.connect(self.url, subprotocols=["foxglove.sdk.v1"],
                                          max_size=None) as ws:
                sub = 0
                while not self._stop.is_set():
                    try:
                        frame = await asyncio.wait_for(ws.recv(), 0.1)
                    except TimeoutError:
                        continue
                    if isinstance(frame, str):
                        msg = json.loads(frame)
                        if msg.get("op") == "advertise":
                            subs = []
                            for ch in msg["channels"]:
                                sub += 1
                                subs.append({"id": sub, "channelId": ch["id"]})
                            await ws.send(json.dumps({"op": "subscribe",
                                                      "subscriptions": subs}))
                    else:
                        self.count += 1

        asyncio.run(main())

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="10 drones x 3 minutes, not 30")
    parser.add_argument("--live", action="store_true",
                        help="only the live view: per-tick cost and a mock flight with/without")
    args = parser.parse_args()
    turbine = load_mission(builtin_scenario("wind_turbine"))
    long = long_mission(10, 180.0 if args.quick else 1800.0)
    if args.live:
        from planning.optimizer import plan_mission

        bench_view("wind turbine", plan_mission(turbine))
        bench_view("long (3 min)", circling_plan(long_mission(10, 180.0)))
        bench_live_flight()
        return
    bench("wind turbine", turbine, args.runs)
    bench("long", long, args.runs)


if __name__ == "__main__":
    main()
