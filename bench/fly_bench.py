"""Setpoint-stream benchmark of ``executor fly``: jitter and ground-station CPU vs fleet size.

For N in (3, 10, 30) mock vehicles (sitl_mock, speedup 1, loopback), fly a whole mission (each
drone hovers, moves 1 m and back at Ts = 0.05 s) and report, over the mission phase:

* jitter: |Δt − Ts| between consecutive setpoints as received by each mock (its
  ``--setpoint-log``, wall clock), p50 / p99 / max over all vehicles, and the mean period;
* the ground station's own timing: lateness of each tick's first send after its deadline
  (wake-up, p50/p99) and the time one tick takes to send to every vehicle (p99);
* CPU of the ground station (this process: streamer, receivers, flight log, hooks) in cores,
  from ``time.process_time`` over the mission's wall time;
* late / skipped streamer ticks.

Variants (``--variants``, each flown for every size): ``plain``; ``foxglove`` — the live view
attached (``--foxglove``: the foxglove-sdk WebSocket server, with one client subscribed to every
channel), to show that publishing never delays the stream; ``signed`` — every link signed
(MAVLink 2 signing, the mocks keyed too).

Goal: 30 vehicles at 20 Hz with p99 jitter < 10 ms and under one core. The mocks share the same
machine, so on a small machine their CPU (physics at 250 Hz each) competes with the executor.

    python bench/fly_bench.py [--sizes 3 10 30] [--horizon 20] [--variants plain foxglove signed]
                              [--load N]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from executor.cli.commands.dry_run import MockFleetProcesses, mock_specs
from executor.flight.flight import Flight, FlightOptions
from planning.mission import Mission, mission_from_dict
from planning.trajectory import Plan, VehicleTrajectory

BASE_PORT = 17000
TS = 0.05


def grid_mission(n: int, base_port: int, horizon: float) -> Mission:
    """``n`` vehicles on a 2 m grid, each in its own home box."""
    cols = int(np.ceil(np.sqrt(n)))
    vehicles = []
    for i in range(n):
        x, y = 2.0 * (i % cols), 2.0 * (i // cols)
        vehicles.append({
            "id": f"uav{i + 1}", "url": f"udpin://127.0.0.1:{base_port + i}", "sysid": i + 1,
            "autopilot": "px4", "start": [x, y, 1.0],
            "home": {"min": [x - 0.6, y - 0.6, 0.0], "max": [x + 0.6, y + 0.6, 2.0]},
            "limits": {"velocity": [1.0, 1.0, 1.0], "acceleration": [1.0, 1.0, 1.0]}})
    size = 2.0 * cols + 4.0
    return mission_from_dict({
        "name": f"bench{n}",
        "world": {"origin": {"lat": 50.0764, "lon": 14.4180, "alt": 250.0},
                  "workspace": {"min": [-3.0, -3.0, 0.0], "max": [size, size, 5.0]}},
        "vehicles": vehicles,
        "timing": {"ts": TS, "horizon": horizon, "home_hold": 1.0},
    }, f"<bench {n}>")


def hover_plan(mission: Mission) -> Plan:
    """Hover, 1 m east in 4 s (minimum jerk), hover, back, hover."""
    trajs = {}
    n = mission.timing.steps
    t = np.arange(n + 1) * TS
    for v in mission.vehicles:
        p = np.repeat(np.asarray(v.start, float)[None, :], n + 1, axis=0)
        vel = np.zeros_like(p)
        acc = np.zeros_like(p)
        for t0, sign in ((2.0, 1.0), (10.0, -1.0)):
            tau = np.clip((t - t0) / 4.0, 0.0, 1.0)
            s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
            inside = (tau > 0) & (tau < 1)
            p[:, 0] += sign * s
            vel[:, 0] += sign * inside * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / 4.0
            acc[:, 0] += sign * inside * (60 * tau - 180 * tau**2 + 120 * tau**3) / 16.0
        trajs[v.id] = VehicleTrajectory(v.id, t, p, vel, acc, np.zeros(n + 1))
    return Plan(mission=mission, trajectories=trajs, feasible=True)


class LiveClient:
    """A Foxglove WebSocket client subscribed to every channel (counts what arrives)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.messages = 0
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()
        self._ready.wait(10.0)

    async def _main(self) -> None:
        import websockets

        async with websockets.connect(self.url, max_size=None, subprotocols=[
                "foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            self._ready.set()
            next_id = 1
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
                            subs.append({"id": next_id, "channelId": ch["id"]})
                            next_id += 1
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.messages += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def run_size(n: int, horizon: float, base_port: int, log: bool = True,
             variant: str = "plain") -> dict[str, float]:
    plan = hover_plan(grid_mission(n, base_port, horizon))
    with tempfile.TemporaryDirectory() as tmp:
        tmpdir = Path(tmp)
        specs = mock_specs(plan, 1.0)
        signing = None
        if variant == "signed":
            from executor.flight.flight import signing_configs
            from vehicles.signing import write_key

            key = tmpdir / "fleet.key"
            write_key(key)
            signing = signing_configs(plan.mission, fleet_key=key)
        for s in specs:
            s.setpoint_log = str(tmpdir / f"sp-{s.vehicle_id}.txt")
            if variant == "signed":
                s.signing_key = str(key)
        marks: dict[str, float] = {"start": time.monotonic()}

        def on_event(ev) -> None:
            if ev.kind in ("mission_start", "mission_end"):
                marks[ev.kind] = time.monotonic()
                marks[ev.kind + "_cpu"] = time.process_time()

        client = live = None
        with MockFleetProcesses(specs, ready_timeout=60.0):
            flight = Flight(plan, options=FlightOptions(speedup=1.0, connect_timeout=30.0,
                                                        arrive_timeout=60.0,
                                                        record_timing=True),
                            log_path=tmpdir / "flight.mcap" if log else None, signing=signing)
            flight.add_event_callback(on_event)
            if variant == "foxglove":
                from executor.live import attach
                from executor.live.server import FoxgloveServer

                server = FoxgloveServer("127.0.0.1", 0, name="fly_bench")
                live = attach(flight, plan, server=server)
                client = LiveClient(server.url)
            try:
                result = flight.run()
            finally:
                if client is not None:
                    client.close()
                if live is not None:
                    live.close()
        if not result.ok or "mission_end" not in marks:
            raise RuntimeError(f"{n} vehicles: flight failed ({result.stage}): {result.problems} "
                               f"{flight.lost}")
        w0, w1 = marks["mission_start"], marks["mission_end"]
        cpu = (marks["mission_end_cpu"] - marks["mission_start_cpu"]) / (w1 - w0)
        jitter = []
        means = []
        for s in specs:
            rows = [line.split() for line in Path(s.setpoint_log).read_text().splitlines()
                    if not line.startswith("#")]
            times = np.array([float(r[0]) for r in rows if r[3] == "1"])
            times = times[(times >= w0) & (times <= w1)]
            dt = np.diff(times)
            jitter.append(np.abs(dt - TS))
            means.append(float(dt.mean()))
        j = np.concatenate(jitter) * 1000.0
        timing = np.array(flight.streamer.timing) * 1000.0  # (start, end) of each tick
        wake = timing[:, 0]
        span = timing[:, 1] - timing[:, 0]
        return {"vehicles": n, "variant": variant,
                "live_messages": client.messages if client is not None else 0,
                "jitter_p50_ms": float(np.percentile(j, 50)),
                "jitter_p99_ms": float(np.percentile(j, 99)), "jitter_max_ms": float(j.max()),
                "period_mean_ms": 1000.0 * float(np.mean(means)),
                "gcs_wake_p50_ms": float(np.percentile(wake, 50)),
                "gcs_wake_p99_ms": float(np.percentile(wake, 99)),
                "gcs_tick_p99_ms": float(np.percentile(span, 99)),
                "gcs_cpu_cores": cpu,
                "cpu_s_streamer": flight.streamer.cpu, "cpu_s_receiver": flight.hub.cpu,
                "cpu_s_log": flight.log.cpu if flight.log is not None else 0.0,
                "flight_wall_s": time.monotonic() - marks["start"],
                "late_ticks": flight.streamer.late,
                "skipped_ticks": flight.streamer.skipped}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[3, 10, 30])
    p.add_argument("--horizon", type=float, default=20.0)
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    p.add_argument("--no-log", action="store_true", help="fly without the flight log")
    p.add_argument("--variants", nargs="+", default=["plain"],
                   choices=("plain", "foxglove", "signed"),
                   help="plain, with the Foxglove live view (and a client), signed links")
    p.add_argument("--load", type=int, default=0, metavar="N",
                   help="N busy processes (pure-Python spin loops) beside the measurement")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from busy import busy

    print(f"load: {args.load} busy process(es)")
    with busy(args.load):
        _run(args)


def _run(args: argparse.Namespace) -> None:
    rows = []
    runs = [(n, v) for n in args.sizes for v in args.variants]
    for i, (n, variant) in enumerate(runs):
        row = run_size(n, args.horizon, BASE_PORT + 100 * i, log=not args.no_log,
                       variant=variant)
        rows.append(row)
        extra = f" ({row['live_messages']} live messages)" if variant == "foxglove" else ""
        print(f"{n:3d} vehicles, {variant:8s}{extra}: jitter p50 "
              f"{row['jitter_p50_ms']:5.2f} ms, p99 "
              f"{row['jitter_p99_ms']:5.2f} ms, max {row['jitter_max_ms']:6.2f} ms, "
              f"mean period {row['period_mean_ms']:6.3f} ms | GCS wake-up p50 "
              f"{row['gcs_wake_p50_ms']:.2f} p99 {row['gcs_wake_p99_ms']:.2f} ms, tick p99 "
              f"{row['gcs_tick_p99_ms']:.2f} ms, CPU "
              f"{row['gcs_cpu_cores']:.2f} cores, late {row['late_ticks']}, "
              f"skipped {row['skipped_ticks']} | CPU s over {row['flight_wall_s']:.0f} s: "
              f"streamer {row['cpu_s_streamer']:.1f}, receiver {row['cpu_s_receiver']:.1f}, "
              f"log {row['cpu_s_log']:.1f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
