"""Benchmark of sitl_mock: its flight figures next to the real autopilots', then the
simulated-time / wall-time ratio and sustained telemetry rate.

    python bench/sitl_bench.py [--quick] [--figures-only | --speed-only | --lossy-only |
                                --wire-only] [--seeds N]

0. figures (tests/sitl/mock_figures.py, in process, medians over seeds, PX4 realism on):
   3 m step and 3 m climb, the "Why PX4 lags" table (8 m line at 1 m/s, per kind of setpoint),
   circle tracking, hover wander, timings; for ArduPilot the 3 m step and tracking. Each line
   shows the reference measured on real PX4 SIH / ArduCopter SITL.

1. in-process: one flying vehicle (physics 250 Hz, controller, default telemetry encoded)
   on one core, no sockets: the ratio is the per-vehicle capacity.
2. one process over UDP, free running (speedup 1000, the runner slips to what it can do).
3. 10 processes over UDP at x10 (the goal: each keeps up, telemetry at its nominal rates)
   and free running (capacity of this machine shared by 10 vehicles).

4. (``--lossy-only``) the ground station's mode changes over a link losing 20 % each way
   (``--packet-loss 20,both``), alternating the round-1 command (three sends, the ack the only
   proof) and ``VehicleDriver.set_mode`` (five sends, a heartbeat showing the mode proves it
   too): the share that succeeds and the time it takes (link-clock seconds, medians, p95).

5. (``--wire-only``) the wall-clock figures of tests/sitl/test_sitl_wire.py, which the tests
   check in simulated time only (they depend on this machine's load): at x4 the sim/wall
   ratio seen by a ground station and LOCAL_POSITION_NED per wall second (nominal x4 and
   120/s); a 40 Hz setpoint stream as the mock logs it (wall period 25 ms, sim/wall x4); with
   50 % downlink loss, LOCAL_POSITION_NED per wall second (60/s); with 400 ms one-way latency
   (simulated), a command's wall round trip (>= 200 ms at x4).

Ports come from tests/ports.py (the kernel's or a random free block), never fixed numbers.

Vehicles fly during the measurement (takeoff, then DO_REPOSITION legs of 40 m), so the
position controller runs. The ground station here decodes only LOCAL_POSITION_NED headers
(time_boot_ms), so that the client does not eat the CPU it measures. Figures are medians.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import statistics
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl_mock.launcher import MockFleet, VehicleSpec, default_home  # noqa: E402

TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path.append(str(TESTS))
sys.path.append(str(TESTS / "sitl"))
from ports import free_block  # noqa: E402  (the tests' one free-port helper)

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
NAN = float("nan")


def in_process_ratio(sim_seconds: float) -> float:
    """Wall-clock capacity of one flying vehicle, transport excluded (bytes still packed)."""
    from sitl_mock.autopilot import AutopilotConfig, create_autopilot
    from sitl_mock.controller import Setpoint

    sent = [0]

    def sink(buf: bytes) -> None:
        sent[0] += 1

    ap = create_autopilot(AutopilotConfig(ready_delay=0.5, state_file=None), sink)
    while ap.sim_time < 0.6:
        ap.step()
    ap.arm()
    ap.start_takeoff(5.0)
    while ap.mode != "HOLD" and ap.sim_time < 20:
        ap.step()
    ap.mode = "OFFBOARD"
    t0 = time.perf_counter()
    s0 = ap.sim_time
    k = 0
    while ap.sim_time - s0 < sim_seconds:
        if k % 25 == 0:  # a 10 Hz setpoint stream (simulated time)
            t = ap.sim_time
            ap.ext_sp = Setpoint(x=10 * (t % 20 > 10), y=0.0, z=-5.0, yaw=0.0)
            ap.sp_last = t
        ap.step()
        k += 1
    return (ap.sim_time - s0) / (time.perf_counter() - t0)


class Watcher:
    """Bind the ground-station ports; track time_boot_ms of LOCAL_POSITION_NED per vehicle."""

    def __init__(self, ports: list[int]) -> None:
        self.socks = []
        for p in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind(("127.0.0.1", p))
            s.setblocking(False)
            self.socks.append(s)
        self.remote: list[tuple[str, int] | None] = [None] * len(ports)
        self.boot_ms = [0] * len(ports)
        self.count = [0] * len(ports)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.lock = threading.Lock()
        self.running = True
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        import select

        while self.running:
            ready, _, _ = select.select(self.socks, [], [], 0.05)
            for s in ready:
                i = self.socks.index(s)
                while True:
                    try:
                        data, addr = s.recvfrom(65536)
                    except BlockingIOError:
                        break
                    self.remote[i] = addr
                    # MAVLink 2 header: 0xFD len incompat compat seq sys comp msgid(3)
                    if len(data) >= 14 and data[0] == 0xFD and data[7] == LPN and \
                            data[8] == 0 and data[9] == 0:
                        self.boot_ms[i] = struct.unpack_from("<I", data, 10)[0]
                        self.count[i] += 1

    def command(self, i: int, cmd: int, *p: float) -> None:
        params = list(p) + [0.0] * (7 - len(p))
        msg = self.mav.command_long_encode(i + 1, 1, cmd, 0, *params)
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.remote[i] is not None:
            self.socks[i].sendto(buf, self.remote[i])

    def close(self) -> None:
        self.running = False
        self.thread.join()
        for s in self.socks:
            s.close()


#: the mock's PX4 port layout: vehicle i sends to ``base + i`` and binds ``base + PX4_BANK + i``
PX4_BANK = 40


def free_base(n: int) -> int:
    """A free base port for ``n`` <= 40 vehicles in the mock's PX4 layout."""
    assert n <= PX4_BANK
    return free_block(2, PX4_BANK)


def fleet_run(n: int, speedup: float, window: float, repeats: int):
    """Fly n vehicles at ``speedup``; per window: sim/wall ratio and LPN rate per vehicle."""
    base = free_base(n)
    specs = [VehicleSpec(i, i + 1, default_home(i)) for i in range(n)]
    logs = tempfile.mkdtemp(prefix="sitl_bench_")  # the vehicles' stderr (slip warnings)
    fleet = MockFleet(specs, speedup=speedup, ready_delay=0.5, base_port=base, log_dir=logs)
    w = Watcher([fleet.gcs_port(s) for s in specs])
    ratios: list[float] = []
    rates_sim: list[float] = []
    try:
        fleet.start()
        deadline = time.monotonic() + 10
        while any(r is None for r in w.remote) or min(w.boot_ms) < 1200:
            if time.monotonic() > deadline:
                raise RuntimeError("vehicles did not come up")
            time.sleep(0.05)
        for i in range(n):
            w.command(i, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            w.command(i, mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN,
                      specs[i].home[2] + 5.0)
        time.sleep(max(0.5, 6.0 / speedup))
        leg = 0
        for _ in range(repeats):
            leg += 1
            for i in range(n):  # fly 40 m legs so the controller works all along
                lat, lon = specs[i].home[:2]
                w.command(i, mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN,
                          lat + (leg % 2) * 40 / 111_195.0, lon, specs[i].home[2] + 5.0)
            time.sleep(0.2)
            b0, c0, t0 = list(w.boot_ms), list(w.count), time.monotonic()
            time.sleep(window)
            b1, c1, t1 = list(w.boot_ms), list(w.count), time.monotonic()
            for i in range(n):
                dsim = (b1[i] - b0[i]) / 1000.0
                ratios.append(dsim / (t1 - t0))
                if dsim > 0:
                    rates_sim.append((c1[i] - c0[i]) / dsim)
    finally:
        w.close()
        fleet.stop()
    return statistics.median(ratios), statistics.median(rates_sim), min(ratios)


def _median(fn, seeds: int) -> dict[str, float]:
    runs = [fn(s) for s in range(seeds)]
    return {k: statistics.median(getattr(r, k) for r in runs)
            for k in runs[0].__dataclass_fields__ if isinstance(getattr(runs[0], k), float)}


def print_figures(seeds: int) -> None:
    import logging

    import mock_figures as F

    logging.getLogger("sitl_mock").setLevel(logging.ERROR)
    print(f"figures (PX4: medians over {seeds} seeds, realism on; reference = real PX4 SIH / "
          "ArduCopter SITL)")
    st = _median(lambda s: F.step_response("px4", "x", seed=s), max(seeds, 5))
    print(f"  PX4 3 m step:   first within 0.3 m {st['first_within']:.2f} s (real 2.4-3.4), "
          f"overshoot {st['overshoot']:.2f} m (0.28-0.48), peak {st['peak_speed']:.2f} m/s "
          "(1.7-1.85)")
    cl = _median(lambda s: F.climb_from_ground("px4", seed=s), seeds)
    print(f"  PX4 3 m climb:  first within 0.3 m {cl['first_within']:.2f} s (real 4.2-5.4), "
          f"peak {cl['peak_speed']:.2f} m/s (1.4-1.7)")
    ref = {"position+yaw": (1.12, 1.26, 2.1), "+velocity": (0.39, 0.51, 2.1),
           "+acceleration": (0.40, 0.56, 2.2), "+yaw rate": (0.29, 0.31, 0.4),
           "+drag 1.0": (0.19, -0.02, 0.4), "all 0.4 s ahead": (0.21, 0.02, 0.3)}
    print("  PX4 8 m line at 1 m/s      along-track   best-fit lag   heading   "
          "(real PX4 SIH)")
    for variant in F.LINE_VARIANTS:
        f = _median(lambda s, v=variant: F.line_lag("px4", v, seed=s), seeds)
        r = ref[variant]
        print(f"    {variant:<22} {f['along_track_median']:6.2f} m   {f['lag']:+6.2f} s   "
              f"{f['heading_median_deg']:5.1f} deg   ({r[0]:.2f} m, {r[1]:+.2f} s, "
              f"{r[2]:.1f} deg)")
    c = _median(lambda s: F.circle_tracking("px4", seed=s), seeds)
    print(f"  PX4 circle 0.9 m/s, p/v/a: median {c['median']:.2f} m, max {c['max']:.2f} m, "
          f"lag {c['lag']:.2f} s (real PX4 on the paper plan: 0.39-0.68 / 0.75-0.96 m, lag "
          "0.5-0.95 s)")
    w = _median(lambda s: F.hover_wander("px4", seed=s), seeds)
    print(f"  PX4 hover wander: median {w['median_distance']:.2f} m at "
          f"{w['median_speed']:.2f} m/s, max {w['max_distance']:.2f} m (real 0.3-0.4 m at "
          "0.25-0.33 m/s)")
    t = F.timings("px4")
    print(f"  PX4 timings: armable {t.ready_to_arm:.1f} s after boot (real ~7), offboard loss "
          f"-> {t.failsafe_mode} after {t.offboard_loss:.2f} s (1.2-1.5), heartbeat every "
          f"{t.heartbeat_period:.2f} s (1.0)")
    a = F.step_response("ardupilot", "x")
    print(f"  ArduPilot 3 m step: first within 0.3 m {a.first_within:.2f} s (ArduCopter 2.5), "
          f"settled {a.settled:.2f} s (3.0), overshoot {a.overshoot:.2f} m (0.17), peak "
          f"{a.peak_speed:.2f} m/s (1.8)")
    ac = F.circle_tracking("ardupilot")
    al = F.line_lag("ardupilot", "+acceleration")
    print(f"  ArduPilot tracking: circle median {ac.median:.3f} m, lag {ac.lag:+.2f} s; line "
          f"p/v/a {al.along_track_median:.3f} m, lag {al.lag:+.2f} s (ArduCopter on the paper "
          "plan: 0.05-0.07 m median)")


class _ScaledClock:
    """The link clock of a flight at ``speedup`` (link-clock s = the mock's simulated s)."""

    def __init__(self, speedup: float) -> None:
        self.speedup = speedup
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup


def lossy_commands(n: int, speedup: float = 5.0, loss: int = 20) -> None:
    """Mode changes over a lossy link: round-1 (ack only, 3 sends) against set_mode."""
    from vehicles.driver import VehicleDriver
    from vehicles.frames import Geodetic

    spec = VehicleSpec(0, 1, default_home(0), extra_args=("--packet-loss", f"{loss},both"))
    with MockFleet([spec], speedup=speedup, ready_delay=1.0, base_port=free_base(1)) \
            as fleet:
        clock = _ScaledClock(speedup)
        drv = VehicleDriver("uav1", fleet.urls[0], "px4", Geodetic(*default_home(0)),
                            clock=clock)
        drv.connect(30 * speedup)
        out: dict[str, list[tuple[bool, float, str]]] = {"round-1": [], "state-confirmed": []}
        try:
            for i in range(2 * n):
                mode = ("AUTO.LAND", "AUTO.LOITER")[(i // 2) % 2]
                style = ("round-1", "state-confirmed")[i % 2]
                t0 = clock.now()
                if style == "round-1":
                    res = drv.commander.command_long(mavlink.MAV_CMD_DO_SET_MODE,
                                                     drv.autopilot.mode_params(mode), retries=3)
                    out[style].append((res.accepted, clock.now() - t0, "ack"))
                else:
                    try:
                        res = drv.set_mode(mode)
                        out[style].append((True, clock.now() - t0, res.confirmed_by))
                    except Exception:  # noqa: BLE001 - a failure is what is counted
                        out[style].append((False, clock.now() - t0, "-"))
                deadline = time.monotonic() + 10.0
                while drv.state().mode != mode and time.monotonic() < deadline:
                    time.sleep(0.01)  # same start state for the next command
        finally:
            drv.close()
    print(f"mode changes over a link losing {loss} % each way ({n} each, x{speedup:g}):")
    for style, rows in out.items():
        ok = [t for good, t, _ in rows if good]
        by_state = sum(1 for good, _, by in rows if good and by == "state")
        times = sorted(ok) or [float("nan")]
        p95 = times[min(len(times) - 1, int(0.95 * len(times)))]
        print(f"  {style:16s} succeeded {len(ok):3d}/{len(rows)} "
              f"({100 * len(ok) / len(rows):5.1f} %), {by_state} confirmed by the heartbeat; "
              f"time median {statistics.median(times):.3f} s, p95 {p95:.2f} s (link clock)")


def _wire_fleet(extra: tuple[str, ...] = (), **kw):
    spec = VehicleSpec(0, 1, default_home(0), extra_args=extra)
    return MockFleet([spec], speedup=4.0, ready_delay=1.0, base_port=free_base(1), **kw)


def wire_figures(window: float) -> None:
    """The wall-clock figures tests/sitl/test_sitl_wire.py no longer asserts (printed)."""
    from sitl_gcs import Gcs, M

    def lpn_window(g) -> tuple[float, float]:
        """(sim/wall ratio, LOCAL_POSITION_NED per wall s) over ``window`` wall seconds."""
        g.wait_msg("LOCAL_POSITION_NED", 20)
        time.sleep(0.3)
        with g.lock:
            t0, m0 = g.history["LOCAL_POSITION_NED"][-1]
            n0 = len(g.history["LOCAL_POSITION_NED"])
        time.sleep(window)
        with g.lock:
            t1, m1 = g.history["LOCAL_POSITION_NED"][-1]
            n1 = len(g.history["LOCAL_POSITION_NED"])
        return (m1.time_boot_ms - m0.time_boot_ms) / 1000.0 / (t1 - t0), (n1 - n0) / (t1 - t0)

    print(f"wire figures at x4 (one vehicle, {window:g} s wall windows; load-dependent):")
    with _wire_fleet() as fleet:
        g = Gcs(fleet.gcs_port(fleet.specs[0]))
        try:
            g.wait_connected(20)
            ratio, rate = lpn_window(g)
        finally:
            g.close()
    print(f"  speedup: sim/wall x{ratio:.2f} (asked x4), LOCAL_POSITION_NED {rate:.0f}/s wall "
          "(nominal 120)")
    logs = Path(tempfile.mkdtemp(prefix="sitl_bench_sp_"))
    try:
        with _wire_fleet(setpoint_log_dir=logs) as fleet:
            g = Gcs(fleet.gcs_port(fleet.specs[0]))
            try:
                g.wait_connected(20)
                g.wait_msg("LOCAL_POSITION_NED", 20)
                g.stream_hz = 40.0
                g.stream = lambda: g.position_setpoint(1, 2.0, 1.0, -4.0)
                time.sleep(window)
                g.stream = None
            finally:
                g.close()
            fleet.stop()
            rows = [tuple(float(v) for v in ln.split())
                    for ln in (logs / "setpoints_sys1.log").read_text().splitlines()[1:]]
    finally:
        shutil.rmtree(logs, ignore_errors=True)
    walls, sims = [r[0] for r in rows], [r[1] for r in rows]
    wall_p = (walls[-1] - walls[0]) / max(1, len(walls) - 1)
    sim_p = (sims[-1] - sims[0]) / max(1, len(sims) - 1)
    print(f"  setpoints streamed at 40 Hz wall: {len(rows)} logged, wall period "
          f"{wall_p * 1e3:.1f} ms (nominal 25), sim/wall x{sim_p / wall_p:.2f} (nominal 4)")
    with _wire_fleet(("--packet-loss", "50,down")) as fleet:
        g = Gcs(fleet.gcs_port(fleet.specs[0]))
        try:
            g.wait_connected(20)
            _, rate = lpn_window(g)
        finally:
            g.close()
    print(f"  50 % downlink loss: LOCAL_POSITION_NED {rate:.0f}/s wall (nominal 60)")
    with _wire_fleet(("--latency", "400")) as fleet:
        g = Gcs(fleet.gcs_port(fleet.specs[0]))
        try:
            g.wait_connected(20)
            trips = []
            for _ in range(5):
                t0 = time.monotonic()
                g.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                          timeout=15)
                trips.append(time.monotonic() - t0)
        finally:
            g.close()
    print(f"  400 ms one-way latency (simulated): command round trip median "
          f"{statistics.median(trips) * 1e3:.0f} ms wall, min {min(trips) * 1e3:.0f} ms "
          "(nominal >= 200 at x4)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter windows")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per PX4 figure")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--figures-only", action="store_true")
    g.add_argument("--speed-only", action="store_true")
    g.add_argument("--lossy-only", action="store_true",
                   help="only the mode changes over a 20 %% lossy link")
    g.add_argument("--wire-only", action="store_true",
                   help="only the wall-clock figures of the wire conformance tests")
    ap.add_argument("--commands", type=int, default=100, help="mode changes per style (lossy)")
    a = ap.parse_args()
    window, repeats = (1.5, 2) if a.quick else (3.0, 3)
    if a.lossy_only:
        lossy_commands(a.commands)
        return 0
    if a.wire_only:
        wire_figures(window)
        return 0
    print(f"sitl_mock benchmark on {os.cpu_count()} cores (python {sys.version.split()[0]})")
    if not a.speed_only:
        print_figures(a.seeds)
    if a.figures_only:
        return 0
    r = [in_process_ratio(60.0 if a.quick else 120.0) for _ in range(3)]
    print(f"in-process, 1 flying vehicle, 1 core:      sim/wall x{statistics.median(r):7.1f}")
    med, rate, _ = fleet_run(1, 1000.0, window, repeats)
    print(f"UDP, 1 vehicle, free running:             sim/wall x{med:7.1f}   "
          f"LOCAL_POSITION_NED {rate:5.1f} Hz (sim)")
    med, rate, worst = fleet_run(10, 10.0, window, repeats)
    print(f"UDP, 10 vehicles at x10:                  sim/wall x{med:7.1f} (worst x{worst:.1f})"
          f"   LOCAL_POSITION_NED {rate:5.1f} Hz (sim) = {rate * med:6.0f} msg/s wall each")
    med, rate, worst = fleet_run(10, 1000.0, window, repeats)
    print(f"UDP, 10 vehicles, free running:           sim/wall x{med:7.1f} each "
          f"(worst x{worst:.1f}, total x{10 * med:.0f})   LOCAL_POSITION_NED {rate:5.1f} Hz")
    lossy_commands(30 if a.quick else a.commands)
    wire_figures(window)
    return 0


if __name__ == "__main__":
    sys.exit(main())
