"""Benchmark of sitl_mock: simulated-time / wall-time ratio and sustained telemetry rate.

    python bench/sitl_bench.py [--quick]

1. in-process: one flying vehicle (physics 250 Hz, controller, default telemetry encoded)
   on one core, no sockets: the ratio is the per-vehicle capacity.
2. one process over UDP, free running (speedup 1000, the runner slips to what it can do).
3. 10 processes over UDP at x10 (the goal: each keeps up, telemetry at its nominal rates)
   and free running (capacity of this machine shared by 10 vehicles).

Vehicles fly during the measurement (takeoff, then DO_REPOSITION legs of 40 m), so the
position controller runs. The ground station here decodes only LOCAL_POSITION_NED headers
(time_boot_ms), so that the client does not eat the CPU it measures. Figures are medians.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import struct
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl_mock.launcher import MockFleet, VehicleSpec, default_home  # noqa: E402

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


def free_base(n: int, start: int) -> int:
    """First base port from ``start`` (steps of 100) whose 2 n ports are all free."""
    for base in range(start, 60000, 100):
        ok = True
        for p in [base + i for i in range(n)] + [base + 40 + i for i in range(n)]:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", p))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free port range")


def fleet_run(n: int, speedup: float, base: int, window: float, repeats: int):
    """Fly n vehicles at ``speedup``; per window: sim/wall ratio and LPN rate per vehicle."""
    base = free_base(n, base)
    specs = [VehicleSpec(i, i + 1, default_home(i)) for i in range(n)]
    import tempfile

    logs = tempfile.mkdtemp(prefix="sitl_bench_")  # the vehicles' stderr (slip warnings)
    fleet = MockFleet(specs, speedup=speedup, ready_delay=0.5, base_port=base, log_dir=logs)
    w = Watcher([fleet.gcs_port(s) for s in specs])
    ratios: list[float] = []
    rates_sim: list[float] = []
    try:
        fleet.start()
        deadline = time.monotonic() + 10
        while any(r is None for r in w.remote) or min(w.boot_ms) < 700:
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter windows")
    ap.add_argument("--base-port", type=int, default=17000)
    a = ap.parse_args()
    window, repeats = (1.5, 2) if a.quick else (3.0, 3)
    print(f"sitl_mock benchmark on {os.cpu_count()} cores (python {sys.version.split()[0]})")
    r = [in_process_ratio(60.0 if a.quick else 120.0) for _ in range(3)]
    print(f"in-process, 1 flying vehicle, 1 core:      sim/wall x{statistics.median(r):7.1f}")
    med, rate, _ = fleet_run(1, 1000.0, a.base_port, window, repeats)
    print(f"UDP, 1 vehicle, free running:             sim/wall x{med:7.1f}   "
          f"LOCAL_POSITION_NED {rate:5.1f} Hz (sim)")
    med, rate, worst = fleet_run(10, 10.0, a.base_port + 100, window, repeats)
    print(f"UDP, 10 vehicles at x10:                  sim/wall x{med:7.1f} (worst x{worst:.1f})"
          f"   LOCAL_POSITION_NED {rate:5.1f} Hz (sim) = {rate * med:6.0f} msg/s wall each")
    med, rate, worst = fleet_run(10, 1000.0, a.base_port + 200, window, repeats)
    print(f"UDP, 10 vehicles, free running:           sim/wall x{med:7.1f} each "
          f"(worst x{worst:.1f}, total x{10 * med:.0f})   LOCAL_POSITION_NED {rate:5.1f} Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
