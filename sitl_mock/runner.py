"""Real-time runner: one vehicle on a non-blocking loopback socket (UDP, or a TCP server),
paced by a select loop.

Simulated time advances at ``speedup`` x wall time in physics steps of 1/250 s, stepped in
batches of at most ``BATCH_STEPS`` between socket polls. The loop wakes to step at most every
``MIN_WAKE_WALL_S`` of wall time (at x4 two steps at a time, at x1 and x2 every step); a
datagram still wakes it at once and is delivered before the next step is taken, so what it
carries takes effect at the next step, never later: only idle wake-ups are saved. If the
process cannot keep up, the backlog beyond ``MAX_LAG_WALL_S`` is dropped (simulated time slips,
it never jumps), so a starved vehicle runs slower than asked but stays continuous. A slip is
reported, machine-readably, with the prefix ``SIM_SLIP`` (:data:`SLIP_PREFIX`) at most every
5 s of wall time:

* a STATUSTEXT (severity WARNING) ``SIM_SLIP speedup K behind S s`` from the vehicle, S the
  simulated seconds its clock is behind K x wall time since start (cumulative);
* a NAMED_VALUE_FLOAT ``SIM_SLIP`` = S (the same figure) with the vehicle's time_boot_ms;
* on stderr ``sitl_mock: SIM_SLIP sys N: cannot keep up with speedup K; S s of simulated time
  behind (W s wall)``, and the stop line says ``slipped S s``. Link faults (loss, latency, cut,
crash) are applied in the transport, in simulated time; the ground station's address is pinned
(:class:`sitl_mock.transport.PeerGate`) unless the link is signed.
"""

from __future__ import annotations

import logging
import math
import os
import select
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

from sitl_mock.autopilot import create_autopilot
from sitl_mock.config import AutopilotConfig
from sitl_mock.core import Autopilot
from sitl_mock.faults import LinkConditions
from sitl_mock.lockstep import VEHICLE, Lockstep
from sitl_mock.transport import LOOPBACK, PeerGate, TcpLink, UdpLink

log = logging.getLogger("sitl_mock.runner")

BATCH_STEPS = 5
MIN_WAKE_WALL_S = 0.002
MAX_LAG_WALL_S = 0.25
SLIP_PREFIX = "SIM_SLIP"
SLIP_REPORT_S = 5.0
MAX_SPEEDUP = 1000.0


@dataclass
class RunnerConfig:
    autopilot: AutopilotConfig
    local_port: int
    gcs_port: int | None
    speedup: float = 1.0
    setpoint_log: str | None = None
    parent_pid: int | None = None
    duration: float | None = None  # simulated seconds, then exit (benchmarks)
    tcp_port: int | None = None  # serve MAVLink on TCP (ArduPilot SITL style) instead of UDP
    pin_timeout: float = 3.0  # s of silence before another ground station may take over
    lockstep: str | None = None  # a fleet's lockstep file (sitl_mock.lockstep)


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


def parse_stream(parser, data: bytes) -> list:
    """Decode a chunk of a byte stream (TCP): a frame may continue in the next chunk."""
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception as exc:
        log.debug("unparseable bytes: %s", exc)
        msgs = []
    return [m for m in msgs if m.get_type() != "BAD_DATA"]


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
        if not (cfg.speedup > 0.0 and math.isfinite(cfg.speedup)) or cfg.speedup > MAX_SPEEDUP:
            raise ValueError(f"speedup must be a number in (0, {MAX_SPEEDUP:g}]")
        self.cfg = cfg
        self.conditions = LinkConditions()
        self._stop = False
        self.ap: Autopilot | None = None
        seed = cfg.autopilot.seed * 1000 + cfg.autopilot.sysid
        self.gate = PeerGate(self._sim_now, cfg.pin_timeout)
        if cfg.tcp_port is not None:
            self.link: UdpLink | TcpLink = TcpLink(cfg.tcp_port, self.conditions, self._sim_now,
                                                   seed, self.gate)
        else:
            self.link = UdpLink(cfg.local_port, cfg.gcs_port, self.conditions, self._sim_now,
                                seed)
        self.splog = SetpointLog(cfg.setpoint_log, self._sim_now) if cfg.setpoint_log else None
        try:
            self.ap = create_autopilot(cfg.autopilot, self.link.transmit, self.conditions,
                                       self.splog)
        except BaseException:
            self.link.close()
            raise
        self.lockstep: Lockstep | None = None
        if cfg.lockstep is not None:
            try:
                self.lockstep = Lockstep(cfg.lockstep, VEHICLE)
            except BaseException:
                self.link.close()
                raise
        self.held_wall = 0.0  # wall s the lockstep held the vehicle for the ground station
        self.parser = self.ap.dialect.MAVLink(None)
        self.parser.robust_parsing = True
        self._parser_generation = 0
        self.slipped_wall = 0.0

    def _sim_now(self) -> float:
        return self.ap.sim_time if self.ap is not None else 0.0

    def stop(self, *_: object) -> None:
        self._stop = True

    @property
    def url(self) -> str:
        if self.cfg.tcp_port is not None:
            return f"tcp://{LOOPBACK}:{self.cfg.tcp_port}"
        return f"udpin://{LOOPBACK}:{self.cfg.gcs_port or self.cfg.local_port}"

    def _deliver(self, datagrams: list[tuple[bytes, object]]) -> None:
        ap = self.ap
        assert ap is not None
        link = self.link
        gate = self.gate
        stream = link.stream
        if stream and isinstance(link, TcpLink) and link.generation != self._parser_generation:
            self._parser_generation = link.generation
            self.parser = ap.dialect.MAVLink(None)
            self.parser.robust_parsing = True
        for data, addr in datagrams:
            pinning = not ap.signing.active
            decision = gate.admit(addr) if pinning else "open"
            if decision == "drop":
                gate.drop(addr)
                continue
            msgs = parse_stream(self.parser, data) if stream else \
                parse_datagram(self.parser, data)
            for msg in msgs:
                heartbeat = msg.get_type() == "HEARTBEAT" and \
                    msg.get_srcSystem() != ap.cfg.sysid
                if decision == "probe" and not heartbeat:
                    gate.drop(addr)
                    continue
                if not ap.accept(msg):
                    continue
                if pinning:
                    if heartbeat and decision in ("open", "probe"):
                        gate.pin(addr)
                        decision = "pinned"
                    gate.heard(addr)
                    link.remote = gate.pinned if gate.pinned is not None else addr
                else:
                    link.remote = addr  # signed and accepted: reply there
                try:
                    ap.dispatch(msg)
                except Exception:
                    log.exception("error handling %s", msg.get_type())

    @property
    def slipped_sim(self) -> float:
        """Simulated seconds the vehicle's clock is behind speedup x wall time (cumulative)."""
        return self.slipped_wall * self.cfg.speedup

    def report_slip(self) -> None:
        """Say that the vehicle slipped: STATUSTEXT, NAMED_VALUE_FLOAT and stderr, all with
        the :data:`SLIP_PREFIX`."""
        ap = self.ap
        assert ap is not None
        k, behind = self.cfg.speedup, self.slipped_sim
        log.warning("%s sys %d: cannot keep up with speedup %g; %.2f s of simulated time "
                    "behind (%.2f s wall)", SLIP_PREFIX, ap.cfg.sysid, k, behind,
                    self.slipped_wall)
        ap.statustext(4, f"{SLIP_PREFIX} speedup {k:g} behind {behind:.2f} s")
        tb = int(ap.sim_time * 1000.0) & 0xFFFFFFFF
        ap.send(ap.mav.named_value_float_encode(tb, SLIP_PREFIX.encode(), behind))
        if self.link.out_q:
            self.link.flush()

    def run(self) -> int:
        cfg = self.cfg
        ap = self.ap
        assert ap is not None
        k = cfg.speedup
        dt = ap.dt
        # steps due before the loop wakes to step them (1 at x1 and x2, 2 at x4, 5 from x10)
        min_steps = min(BATCH_STEPS, max(1, int(MIN_WAKE_WALL_S * k / dt + 1e-9)))
        wall0 = time.monotonic()
        base = wall0 - ap.sim_time / k  # schedule position b + t/K (sitl_mock.lockstep)
        lock = self.lockstep
        next_housekeeping = wall0
        last_lag_warn = -math.inf
        while not self._stop:
            now = time.monotonic()
            target = (now - wall0) * k
            held = False
            if lock is not None:
                lock.publish(base + ap.sim_time / k)
                allowed = (lock.bound(now) - base) * k
                if target > allowed:  # the ground station is behind: hold, as slip
                    keep = max(allowed, ap.sim_time)
                    wall0 += (target - keep) / k
                    self.held_wall += (target - keep) / k
                    target = keep
                    held = True
            behind = target - ap.sim_time
            if behind > MAX_LAG_WALL_S * k:
                slip = behind / k - MAX_LAG_WALL_S
                wall0 += slip
                self.slipped_wall += slip
                target = (now - wall0) * k
                if now - last_lag_warn > SLIP_REPORT_S:
                    self.report_slip()
                    last_lag_warn = now
            n = int((target - ap.sim_time) / dt)
            if n >= (1 if held else min_steps):
                for _ in range(min(n, BATCH_STEPS)):
                    ap.step()
                    if self.link.out_q:
                        self.link.flush()
                self._deliver(self.link.receive())
                if cfg.duration is not None and ap.sim_time >= cfg.duration:
                    break
            else:
                timeout = max(0.0, (ap.sim_time + min_steps * dt - target) / k)
                if held:
                    timeout = min(timeout, 0.001)  # look at the ground station again soon
                try:
                    readable, _, _ = select.select(self.link.fileno_list(), [], [], timeout)
                except InterruptedError:
                    readable = []
                if readable or self.link.in_q:
                    self._deliver(self.link.receive())
            if now >= next_housekeeping:
                next_housekeeping = now + 0.25
                ap.housekeeping(now)
                if self.splog is not None:
                    self.splog.maybe_flush(now)
                if cfg.parent_pid is not None and os.getppid() != cfg.parent_pid:
                    log.warning("parent %d died; exiting", cfg.parent_pid)
                    break
        wall = time.monotonic() - wall0 + self.slipped_wall + self.held_wall
        sg = ap.signing.counters
        if lock is not None:
            log.info("sys %d: held %.2f s (wall) in lockstep with the ground station",
                     ap.cfg.sysid, self.held_wall)
        log.info("sys %d stopped: sim %.1f s in wall %.1f s (x%.1f, slipped %.2f s), sent %d, "
                 "dropped %d/%d; refused: %d from other addresses, %d by signing (unsigned %d, "
                 "bad signature %d, replay %d, old %d)", ap.cfg.sysid, ap.sim_time, wall,
                 ap.sim_time / max(wall, 1e-9), self.slipped_sim, self.link.sent,
                 self.link.dropped_out,
                 self.link.dropped_in, self.gate.dropped_total, sg.refused,
                 sg.refused_unsigned, sg.refused_bad_signature, sg.refused_replay,
                 sg.refused_old_stream)
        self.close()
        return 0

    def close(self) -> None:
        if self.splog is not None:
            self.splog.close()
            self.splog = None
        if self.ap is not None:
            self.ap.close()
        if self.lockstep is not None:
            self.lockstep.close()
            self.lockstep = None
        self.link.close()


def install_signal_handlers(runner: Runner) -> None:
    signal.signal(signal.SIGTERM, runner.stop)
    signal.signal(signal.SIGINT, runner.stop)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, runner.stop)


def announce_ready(runner: Runner) -> None:
    """Print the one READY line on stdout, then detach stdout (the launcher reads it)."""
    cfg = runner.cfg
    local = cfg.tcp_port if cfg.tcp_port is not None else cfg.local_port
    sg = runner.ap.signing if runner.ap is not None else None
    signing = ""
    if sg is not None and sg.active and sg.secret is not None:
        from sitl_mock.signing import fingerprint

        signing = f" signing={fingerprint(sg.secret)}"
    print(f"READY sysid={cfg.autopilot.sysid} url={runner.url} local={LOOPBACK}:{local}"
          f"{signing}", flush=True)
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except OSError:
        pass
