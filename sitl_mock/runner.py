"""Real-time runner: one vehicle on a non-blocking loopback UDP socket, paced by a select loop.

Simulated time advances at ``speedup`` x wall time in physics steps of 1/250 s, stepped in
batches of at most ``BATCH_STEPS`` between socket polls. If the process cannot keep up, the
backlog beyond ``MAX_LAG_WALL_S`` is dropped (simulated time slips, it never jumps), so a
starved vehicle runs slower than asked but stays continuous. Link faults (loss, latency, cut,
crash) are applied here, in simulated time.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import random
import select
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

from sitl_mock.autopilot import Autopilot, AutopilotConfig
from sitl_mock.faults import LinkConditions

log = logging.getLogger("sitl_mock.runner")

BATCH_STEPS = 5
MAX_LAG_WALL_S = 0.25
LOOPBACK = "127.0.0.1"


@dataclass
class RunnerConfig:
    autopilot: AutopilotConfig
    local_port: int
    gcs_port: int
    speedup: float = 1.0
    setpoint_log: str | None = None
    parent_pid: int | None = None
    duration: float | None = None  # simulated seconds, then exit (benchmarks)


class UdpLink:
    """The vehicle's MAVLink UDP endpoint with packet loss, latency, cut and crash."""

    def __init__(self, local_port: int, gcs_port: int, conditions: LinkConditions,
                 clock: Callable[[], float], seed: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((LOOPBACK, local_port))
        self.sock.setblocking(False)
        self.remote: tuple[str, int] = (LOOPBACK, gcs_port)
        self.conditions = conditions
        self.clock = clock
        self.rng = random.Random(f"link-{seed}")
        self.out_q: collections.deque[tuple[float, bytes]] = collections.deque()
        self.in_q: collections.deque[tuple[float, bytes]] = collections.deque()
        self.sent = self.dropped_out = self.received = self.dropped_in = 0

    def transmit(self, buf: bytes) -> None:
        c = self.conditions
        if c.crashed or c.cut or (c.loss_down > 0.0 and self.rng.random() < c.loss_down):
            self.dropped_out += 1
            return
        if c.latency_s > 0.0:
            self.out_q.append((self.clock() + c.latency_s, buf))
            return
        self._sendto(buf)

    def _sendto(self, buf: bytes) -> None:
        try:
            self.sock.sendto(buf, self.remote)
            self.sent += 1
        except OSError as exc:  # nobody listening yet, buffer full: a radio would lose it too
            self.dropped_out += 1
            log.debug("send failed: %s", exc)

    def receive(self) -> list[bytes]:
        """Datagrams now deliverable to the autopilot (after loss and latency)."""
        out: list[bytes] = []
        c = self.conditions
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                log.debug("recv failed: %s", exc)
                break
            if c.crashed or c.cut or (c.loss_up > 0.0 and self.rng.random() < c.loss_up):
                self.dropped_in += 1
                continue
            self.received += 1
            if addr[0] == LOOPBACK:
                self.remote = addr  # reply to whoever talks to us, as PX4 does
            if c.latency_s > 0.0:
                self.in_q.append((self.clock() + c.latency_s, data))
            else:
                out.append(data)
        if self.in_q:
            now = self.clock()
            while self.in_q and self.in_q[0][0] <= now:
                out.append(self.in_q.popleft()[1])
        return out

    def flush(self) -> None:
        if self.out_q:
            now = self.clock()
            while self.out_q and self.out_q[0][0] <= now:
                buf = self.out_q.popleft()[1]
                if not (self.conditions.crashed or self.conditions.cut):
                    self._sendto(buf)

    def close(self) -> None:
        self.sock.close()


class SetpointLog:
    """One line per received SET_POSITION_TARGET_*: wall monotonic s, sim s, msg id, accepted."""

    FLUSH_S = 0.5

    def __init__(self, path: str, clock: Callable[[], float]) -> None:
        self.f: TextIO = open(path, "w", buffering=1 << 16)  # noqa: SIM115
        self.f.write("# wall_monotonic_s sim_s msg_id accepted\n")
        self.clock = clock
        self._last_flush = time.monotonic()

    def __call__(self, msg_id: int, accepted: bool) -> None:
        self.f.write(f"{time.monotonic():.6f} {self.clock():.6f} {msg_id} {int(accepted)}\n")

    def maybe_flush(self, now: float) -> None:
        if now - self._last_flush >= self.FLUSH_S:
            self.f.flush()
            self._last_flush = now

    def close(self) -> None:
        self.f.flush()
        self.f.close()


def parse_datagram(parser, data: bytes) -> list:
    """Decode one UDP datagram; malformed bytes are skipped and a truncated frame at the end
    does not leak into the next datagram (MAVLink frames never span UDP datagrams)."""
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception as exc:  # malformed input must never kill the vehicle
        log.debug("unparseable datagram: %s", exc)
        msgs = []
    if parser.buf_len():
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = 8  # HEADER_LEN_V1 + 2: look for a new frame
    return [m for m in msgs if m.get_type() != "BAD_DATA"]


class Runner:
    """Owns the link, the autopilot and the loop."""

    def __init__(self, cfg: RunnerConfig) -> None:
        if not (cfg.speedup > 0.0 and math.isfinite(cfg.speedup)):
            raise ValueError("speedup must be a positive number")
        self.cfg = cfg
        self.conditions = LinkConditions()
        self._stop = False
        self.ap: Autopilot | None = None
        self.link = UdpLink(cfg.local_port, cfg.gcs_port, self.conditions, self._sim_now,
                            cfg.autopilot.seed * 1000 + cfg.autopilot.sysid)
        self.splog = SetpointLog(cfg.setpoint_log, self._sim_now) if cfg.setpoint_log else None
        self.ap = Autopilot(cfg.autopilot, self.link.transmit, self.conditions, self.splog)
        self.parser = self.ap.dialect.MAVLink(None)
        self.parser.robust_parsing = True
        self.slipped_wall = 0.0

    def _sim_now(self) -> float:
        return self.ap.sim_time if self.ap is not None else 0.0

    def stop(self, *_: object) -> None:
        self._stop = True

    def _deliver(self, datagrams: list[bytes]) -> None:
        ap = self.ap
        for data in datagrams:
            for msg in parse_datagram(self.parser, data):
                try:
                    ap.handle(msg)
                except Exception:
                    log.exception("error handling %s", msg.get_type())

    def run(self) -> int:
        cfg = self.cfg
        ap = self.ap
        k = cfg.speedup
        dt = ap.dt
        sock = self.link.sock
        wall0 = time.monotonic()
        next_housekeeping = wall0
        last_lag_warn = -math.inf
        while not self._stop:
            now = time.monotonic()
            target = (now - wall0) * k
            behind = target - ap.sim_time
            if behind > MAX_LAG_WALL_S * k:
                slip = behind / k - MAX_LAG_WALL_S
                wall0 += slip
                self.slipped_wall += slip
                target = (now - wall0) * k
                if now - last_lag_warn > 5.0:
                    log.warning("sys %d cannot keep up with speedup %.1f; slipping",
                                ap.cfg.sysid, k)
                    last_lag_warn = now
            n = int((target - ap.sim_time) / dt)
            if n > 0:
                for _ in range(min(n, BATCH_STEPS)):
                    ap.step()
                    if self.link.out_q:
                        self.link.flush()
                self._deliver(self.link.receive())
                if cfg.duration is not None and ap.sim_time >= cfg.duration:
                    break
            else:
                timeout = max(0.0, (ap.sim_time + dt - target) / k)
                try:
                    readable, _, _ = select.select([sock], [], [], timeout)
                except InterruptedError:
                    readable = []
                if readable or self.link.in_q:
                    self._deliver(self.link.receive())
            if now >= next_housekeeping:
                next_housekeeping = now + 0.25
                if self.splog is not None:
                    self.splog.maybe_flush(now)
                if cfg.parent_pid is not None and os.getppid() != cfg.parent_pid:
                    log.warning("parent %d died; exiting", cfg.parent_pid)
                    break
        wall = time.monotonic() - wall0 + self.slipped_wall
        log.info("sys %d stopped: sim %.1f s in wall %.1f s (x%.1f), sent %d, dropped %d/%d",
                 ap.cfg.sysid, ap.sim_time, wall, ap.sim_time / max(wall, 1e-9),
                 self.link.sent, self.link.dropped_out, self.link.dropped_in)
        self.close()
        return 0

    def close(self) -> None:
        if self.splog is not None:
            self.splog.close()
            self.splog = None
        self.link.close()


def install_signal_handlers(runner: Runner) -> None:
    signal.signal(signal.SIGTERM, runner.stop)
    signal.signal(signal.SIGINT, runner.stop)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, runner.stop)


def announce_ready(runner: Runner) -> None:
    """Print the one READY line on stdout, then detach stdout (the launcher reads it)."""
    cfg = runner.cfg
    print(f"READY sysid={cfg.autopilot.sysid} url=udpin://{LOOPBACK}:{cfg.gcs_port} "
          f"local={LOOPBACK}:{cfg.local_port}", flush=True)
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except OSError:
        pass
