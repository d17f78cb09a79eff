"""Conformance bench: fly the built-in plan on real PX4 SIH SITL and ArduCopter SITL.

A launcher, not a builder: it is given a built PX4 SITL tree (``--px4 DIR``, with
``build/px4_sitl_default/bin/px4``) and/or a built ``arducopter`` binary (``--ardupilot BIN``),
starts one autopilot instance per vehicle of the mission on free loopback ports with its home at
the vehicle's first sample (PX4: SIH ``sihsim_quadx``, each instance in its own fresh working
directory; ``--px4-param`` and ``--px4-start-z``: :mod:`conformance_px4`; ArduPilot: its
own ``--home`` and a distinct ``MAV_SYSID``), and runs, per flavour, through the ``executor``
command line exactly as a user would:

* ``--flights K`` normal flights of the plan (``executor fly``, monitor on);
* one Ctrl-C (SIGINT to the executor's process group) 4 s into the mission;
* one disturbance that forces a replan (ArduPilot: ``SIM_SHOVE_X``/``SIM_SHOVE_TIME``;
  PX4: SIH's drag ``SIH_KDV`` stepped up for 3 s, restored after: :mod:`conformance_px4`);
* a fence read-back: the fence each vehicle holds after ``executor fly --dry-run``, downloaded
  with the mission protocol independently of stlfleet's own client and compared with the
  workspace;
* a parameter-gate refusal (a vehicle's speed limit set below the plan's: exit 2 naming it).

After every flight each vehicle is asked on its own second link (PX4: the GCS port; ArduPilot:
SERIAL1) for its HEARTBEAT (armed flag, mode) and EXTENDED_SYS_STATE (landed state): the end
state comes from the autopilot, not from the executor's exit code. Instances are restarted
between flights when the previous flight left one armed, off the ground or outside its home box.
One table per flavour: verdict, ρ, tracking median/max, best-fit lag, heading median/max (as
the executor received it) and by the vehicle's own clock (:mod:`vehicle_clock`: without the
ground station's receive delay), replans (method, late), exit code, end states. PX4's ULogs
are kept across restarts (``<out>/px4/ulogs``).

Every socket is on 127.0.0.1. The autopilots themselves may address other hosts (PX4's GCS link
broadcasts when configured to): run the bench in a network namespace that has only loopback,
which the bench checks::

    ip netns add sitl; ip netns exec sitl ip link set lo up
    ip netns exec sitl python bench/conformance.py --px4 ~/PX4-Autopilot \
        --ardupilot ~/ardupilot/build/sitl/bin/arducopter --flights 10

``--allow-network`` skips the check (the operator takes responsibility for the traffic).
"""

from __future__ import annotations

import argparse
import codecs
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import yaml  # noqa: E402
from conformance_px4 import (  # noqa: E402
    Disturbance,
    deviation_after,
    parse_params,
    px4_param_env,
    read_log,
    replans_of,
)
from conformance_table import _f, summary, table  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from rich.console import Console  # noqa: E402
from vehicle_clock import heading_by_vehicle_clock  # noqa: E402

from planning.mission import Mission, load_mission  # noqa: E402
from vehicles.frames import enu_to_geodetic  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
console = Console(width=None if sys.stdout.isatty() else 200)
MISSION_START = "mission clock started"
AP_PLAN_YAW_RATE = 0.75 * math.radians(60.0)  # rad/s: 3/4 of stock ATC_SLEW_YAW 6000 cdeg/s


# ---- instances ------------------------------------------------------------------------------

@dataclass
class Instance:
    """One autopilot process: the executor's link (``url``), the bench's own link (``side``)."""

    vehicle_id: str
    flavour: str  # px4 | ardupilot
    index: int
    sysid: int
    url: str
    side: str
    workdir: Path
    proc: subprocess.Popen[bytes] | None = None
    link: Any = None  # the bench's side link, kept for the instance's life (see side_link)


def loopback_only() -> bool:
    """True when the only network interface here is ``lo`` (a loopback-only namespace)."""
    try:
        return sorted(os.listdir("/sys/class/net")) == ["lo"]
    except OSError:
        return False


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_indices(n: int, ports_of: Callable[[int], list[tuple[str, int]]],
                 limit: int = 200) -> list[int]:
    """The first ``n`` instance indices all of whose ports are free."""
    out = []
    for i in range(limit):
        if all((_udp_free if kind == "udp" else _tcp_free)(p) for kind, p in ports_of(i)):
            out.append(i)
            if len(out) == n:
                return out
    raise SystemExit(f"conformance: no {n} free instance slots found")


def px4_ports(i: int) -> list[tuple[str, int]]:
    # px4-rc.mavlink: offboard link local 14580+i → remote 14540+i; GCS link local 18570+i;
    # simulator TCP 4560+i (unused by SIH but bound by some builds)
    return [("udp", 14540 + i), ("udp", 14580 + i), ("udp", 18570 + i)]


def ardupilot_ports(i: int) -> list[tuple[str, int]]:
    # SITL: SERIAL0 TCP 5760+10i, SERIAL1 5762+10i, SERIAL2 5763+10i, RC in UDP 5501+10i
    return [("tcp", 5760 + 10 * i), ("tcp", 5762 + 10 * i), ("tcp", 5763 + 10 * i),
            ("udp", 5501 + 10 * i)]


def vehicle_homes(mission: Mission) -> dict[str, tuple[float, float, float]]:
    """Geodetic home of each vehicle: below its first sample, on the ground (z = 0)."""
    out = {}
    for v in mission.vehicles:
        g = enu_to_geodetic(mission.world.origin, (v.start[0], v.start[1], 0.0))
        out[v.id] = (g.lat, g.lon, g.alt)
    return out


def ardupilot_command(binary: Path, inst: Instance, home: tuple[float, float, float],
                      defaults: str) -> list[str]:
    """The ``arducopter`` command line of one instance. SERIAL0 is ``tcp:0:wait`` by default
    (SITL would not boot until a client connects to it): ``tcp:0`` listens on the same port
    without waiting. ``--sysid`` sets MAV_SYSID (master; the defaults file also names the old
    SYSID_THISMAV for older releases)."""
    lat, lon, alt = home
    return [str(binary), "--model", "+", "--speedup", "1", "-I", str(inst.index),
            "--sysid", str(inst.sysid), "--serial0", "tcp:0",
            "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},0", "--defaults", defaults]


def keep_logs(inst: Instance, dest: Path) -> None:
    """Move the autopilot's own logs (PX4: the ULogs under ``log/``, every topic from boot) out
    of a working directory about to be wiped, to ``dest/<vehicle>``: the heading, estimator
    and controller state of every flight stay readable after a restart."""
    src = inst.workdir / "log"
    if src.is_dir() and any(src.rglob("*.ulg")):
        target = dest / inst.vehicle_id
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(src), str(target))


class Fleet:
    """Start, stop and restart one flavour's instances."""

    def __init__(self, flavour: str, mission: Mission, out: Path, px4_dir: Path | None,
                 ardupilot_bin: Path | None, ardupilot_defaults: list[Path],
                 px4_params: dict[str, float] | None = None) -> None:
        self.flavour, self.mission, self.out = flavour, mission, out
        self.px4_params = dict(px4_params or {})
        self.px4_dir, self.ap_bin, self.ap_defaults = px4_dir, ardupilot_bin, ardupilot_defaults
        self.homes = vehicle_homes(mission)
        ports = px4_ports if flavour == "px4" else ardupilot_ports
        idx = free_indices(len(mission.vehicles), ports)
        self.instances = []
        for v, i in zip(mission.vehicles, idx, strict=True):
            if flavour == "px4":
                url, side, sysid = (f"udpin://127.0.0.1:{14540 + i}",
                                    f"udpout://127.0.0.1:{18570 + i}", i + 1)
            else:
                url, side, sysid = (f"tcp://127.0.0.1:{5760 + 10 * i}",
                                    f"tcp://127.0.0.1:{5762 + 10 * i}", i + 1)
            self.instances.append(Instance(v.id, flavour, i, sysid, url, side,
                                           out / flavour / f"instance_{i}"))
        self.starts = 0

    def start(self) -> None:
        for inst in self.instances:
            if inst.workdir.exists():
                keep_logs(inst, self.out / self.flavour / "ulogs" / f"start{self.starts}")
                shutil.rmtree(inst.workdir)  # fresh parameters and storage: stock defaults
            inst.workdir.mkdir(parents=True)
            log = open(inst.workdir / "autopilot.log", "wb")  # noqa: SIM115 (owned by Popen)
            lat, lon, alt = self.homes[inst.vehicle_id]
            if self.flavour == "px4":
                assert self.px4_dir is not None
                build = self.px4_dir / "build" / "px4_sitl_default"
                env = {**os.environ, "PX4_SIM_MODEL": "sihsim_quadx",
                       "PX4_HOME_LAT": f"{lat:.8f}", "PX4_HOME_LON": f"{lon:.8f}",
                       "PX4_HOME_ALT": f"{alt:.2f}", **px4_param_env(self.px4_params)}
                cmd = [str(build / "bin" / "px4"), "-i", str(inst.index), "-d",
                       str(build / "etc")]
            else:
                assert self.ap_bin is not None
                ids = inst.workdir / "sysid.parm"
                # ArduPilot master names it MAV_SYSID; older releases SYSID_THISMAV (an unknown
                # name in a defaults file is ignored)
                ids.write_text(f"MAV_SYSID {inst.sysid}\nSYSID_THISMAV {inst.sysid}\n")
                defaults = ",".join(str(p) for p in [*self.ap_defaults, ids])
                env = dict(os.environ)
                cmd = ardupilot_command(self.ap_bin, inst, (lat, lon, alt), defaults)
            inst.proc = subprocess.Popen(cmd, cwd=inst.workdir, env=env, stdout=log,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         start_new_session=True)
        self.starts += 1
        for inst in self.instances:
            wait_ready(inst)

    def stop(self) -> None:
        for inst in self.instances:
            close_link(inst)
        for inst in self.instances:
            if inst.proc is not None and inst.proc.poll() is None:
                os.killpg(inst.proc.pid, signal.SIGTERM)
        for inst in self.instances:
            if inst.proc is not None:
                try:
                    inst.proc.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(inst.proc.pid, signal.SIGKILL)
                    inst.proc.wait(5)
                inst.proc = None

    def restart(self) -> None:
        self.stop()
        self.start()


# ---- the bench's own MAVLink link (independent of stlfleet's vehicles/) ----------------------

def side_link(inst: Instance, timeout: float = 20.0) -> mavutil.mavfile:
    """The bench's own link to ``inst``, opened once per instance start and kept: PX4's UDP
    MAVLink instance answers the first partner address it heard (a second socket of the bench,
    on another source port, would be heard but never answered)."""
    if inst.link is not None:
        while inst.link.recv_msg() is not None:  # drop what queued up since the last use
            pass
        return inst.link
    url = inst.side
    if url.startswith("tcp://"):
        conn = mavutil.mavlink_connection("tcp:" + url[len("tcp://"):], source_system=250,
                                          autoreconnect=True)
    else:
        conn = mavutil.mavlink_connection("udpout:" + url[len("udpout://"):],
                                          source_system=250)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if url.startswith("udpout://"):
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                    mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if hb is not None and hb.get_srcComponent() == 1:
            inst.link = conn
            return conn
    conn.close()
    raise TimeoutError(f"{inst.vehicle_id}: no heartbeat on {url}")


def close_link(inst: Instance) -> None:
    if inst.link is not None:
        inst.link.close()
        inst.link = None


def wait_ready(inst: Instance, timeout: float = 90.0) -> None:
    """Heartbeat, a 3-D GPS fix and a home position: the autopilot has booted."""
    conn = side_link(inst, timeout)
    deadline = time.monotonic() + timeout
    fix = home = False
    while time.monotonic() < deadline and not (fix and home):
        # ArduPilot streams nothing on SERIAL1 unless asked (SR1_* 0): ask for both
        for msg_id in (mavutil.mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                       mavutil.mavlink.MAVLINK_MSG_ID_GPS_RAW_INT):
            conn.mav.command_long_send(inst.sysid, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE,
                                       0, msg_id, 0, 0, 0, 0, 0, 0)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            m = conn.recv_match(type=["GPS_RAW_INT", "HOME_POSITION"], blocking=True,
                                timeout=0.2)
            if m is None:
                continue
            if m.get_type() == "GPS_RAW_INT" and m.fix_type >= 3:
                fix = True
            elif m.get_type() == "HOME_POSITION":
                home = True
    if not (fix and home):
        raise TimeoutError(f"{inst.vehicle_id}: no GPS fix / home after {timeout:.0f} s")
    wait_prearm(inst, conn, max(10.0, deadline - time.monotonic()))


PREARM_CHECK = 1 << 28  # MAV_SYS_STATUS_PREARM_CHECK


def wait_prearm(inst: Instance, conn: mavutil.mavfile, timeout: float) -> None:
    """Until the autopilot itself says it could arm: SYS_STATUS health bit
    MAV_SYS_STATUS_PREARM_CHECK (PX4: its arming checks pass in the current mode; ArduPilot:
    its pre-arm checks, which include the EKF using GPS — a fix and a home come > 10 s
    before that on ArduCopter), held for two reports in a row. A user flying a freshly started
    SITL waits for the same; warns (and goes on) when it never comes."""
    deadline = time.monotonic() + timeout
    good = 0
    while time.monotonic() < deadline and good < 2:
        conn.mav.command_long_send(inst.sysid, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE,
                                   0, mavutil.mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                                   0, 0, 0, 0, 0, 0)
        m = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=1.0)
        if m is not None and m.get_srcComponent() == 1:
            good = good + 1 if m.onboard_control_sensors_health & PREARM_CHECK else 0
            time.sleep(0.5)
    if good < 2:
        console.print(f"[yellow]{inst.vehicle_id}: the autopilot's pre-arm check did not pass "
                      f"within {timeout:.0f} s[/]")


def set_param(inst: Instance, name: str, value: float, timeout: float = 10.0) -> float | None:
    """PARAM_SET, confirmed by PARAM_VALUE; returns the value before (None if unknown)."""
    conn = side_link(inst)
    before = None
    conn.mav.param_request_read_send(inst.sysid, 1, name.encode(), -1)
    m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0,
                        condition=f"PARAM_VALUE.param_id=='{name}'")
    if m is not None:
        before = float(m.param_value)
    ptype = m.param_type if m is not None else mavutil.mavlink.MAV_PARAM_TYPE_REAL32
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        conn.mav.param_set_send(inst.sysid, 1, name.encode(), float(value), ptype)
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0,
                            condition=f"PARAM_VALUE.param_id=='{name}'")
        if m is not None and abs(float(m.param_value) - value) < 1e-4 * max(1, abs(value)):
            return before
    raise TimeoutError(f"{inst.vehicle_id}: {name} = {value} not confirmed")


@dataclass
class End:
    reachable: bool
    armed: bool | None = None
    landed: str | None = None
    mode: int | None = None

    @property
    def safe(self) -> bool:
        return self.reachable and self.armed is False and self.landed == "ON_GROUND"

    def short(self) -> str:
        if not self.reachable:
            return "no answer"
        return f"{'armed' if self.armed else 'disarmed'}/{(self.landed or '?').lower()}"


def end_state(inst: Instance, timeout: float = 8.0) -> End:
    """HEARTBEAT armed flag and mode, EXTENDED_SYS_STATE landed state, asked of the autopilot."""
    try:
        conn = side_link(inst, timeout)
    except TimeoutError:
        return End(False)
    armed = landed = mode = None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and (armed is None or landed is None):
        conn.mav.command_long_send(inst.sysid, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE,
                                   0, mavutil.mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                                   0, 0, 0, 0, 0, 0)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            m = conn.recv_match(type=["HEARTBEAT", "EXTENDED_SYS_STATE"], blocking=True,
                                timeout=0.1)
            if m is None or m.get_srcComponent() != 1:
                continue
            if m.get_type() == "HEARTBEAT":
                armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                mode = int(m.custom_mode)
            else:
                landed = mavutil.mavlink.enums["MAV_LANDED_STATE"][m.landed_state].name
                landed = landed.replace("MAV_LANDED_STATE_", "")
    return End(armed is not None, armed, landed, mode)


def download_fence(inst: Instance, timeout: float = 10.0) -> list[tuple[int, float, float]]:
    """The fence items the vehicle holds (command, lat, lon), by the mission protocol."""
    conn = side_link(inst)
    fence_type = mavutil.mavlink.MAV_MISSION_TYPE_FENCE
    conn.mav.mission_request_list_send(inst.sysid, 1, fence_type)
    m = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=timeout)
    if m is None:
        raise TimeoutError(f"{inst.vehicle_id}: no MISSION_COUNT for the fence")
    items = []
    for seq in range(m.count):
        for _ in range(5):
            conn.mav.mission_request_int_send(inst.sysid, 1, seq, fence_type)
            it = conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=1.0)
            if it is not None and it.seq == seq:
                items.append((int(it.command), it.x / 1e7, it.y / 1e7))
                break
        else:
            raise TimeoutError(f"{inst.vehicle_id}: fence item {seq} not received")
    conn.mav.mission_ack_send(inst.sysid, 1, mavutil.mavlink.MAV_MISSION_ACCEPTED,
                              fence_type)
    return items


# ---- runs -----------------------------------------------------------------------------------

@dataclass
class Run:
    kind: str
    code: int | None
    seconds: float
    report: dict[str, Any] | None = None
    ends: dict[str, End] = field(default_factory=dict)
    note: str = ""
    slips: int = 0  # splices flown from the next tick, a few ticks after their time
    clock: dict[str, dict[str, Any]] = field(default_factory=dict)  # heading, vehicle clock
    replans: list[Any] = field(default_factory=list)  # conformance_px4.ReplanRecord, from the log

    @property
    def all_safe(self) -> bool:
        return bool(self.ends) and all(e.safe for e in self.ends.values())


def executor(*args: str) -> list[str]:
    return [sys.executable, "-m", "executor", *args]


def fly(fleet: Fleet, plan: Path, log: Path, kind: str, *, extra: tuple[str, ...] = (),
        during: Callable[[float], None] | None = None, interrupt_at: float | None = None,
        timeout: float = 300.0) -> Run:
    """``executor fly``; ``during(mission_t)`` is called while the mission flies (disturbances),
    ``interrupt_at``: SIGINT that many seconds after the mission clock started."""
    out = log.with_suffix(".out")
    fresh_batteries(fleet)
    connects = [a for inst in fleet.instances
                for a in ("--connect", f"{inst.vehicle_id}={inst.url}")]
    cmd = executor("fly", str(plan), *connects, "--log", str(log), "--no-tui", *extra)
    t0 = time.monotonic()
    with open(out, "w") as sink:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
        started: float | None = None
        interrupted = False
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        os.set_blocking(fd, False)  # a text stream cannot be read non-blocking: bytes, decoded
        decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")

        def read_some() -> str:
            try:
                data = os.read(fd, 65536)
            except BlockingIOError:
                return ""
            return decoder.decode(data)

        buf = ""
        while proc.poll() is None:
            chunk = read_some()
            if chunk:
                sink.write(chunk)
                if during is not None and hasattr(during, "output"):
                    during.output(" ".join((buf[-200:] + chunk).split()))  # wrapped lines
                buf = (buf + chunk)[-4096:]
                if started is None and MISSION_START in buf:
                    started = time.monotonic()
            if started is not None:
                mt = time.monotonic() - started
                if during is not None:
                    during(mt)
                if interrupt_at is not None and not interrupted and mt >= interrupt_at:
                    os.killpg(proc.pid, signal.SIGINT)
                    interrupted = True
            if time.monotonic() - t0 > timeout:
                os.killpg(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.05)
        code = proc.wait()
        os.set_blocking(fd, True)
        rest = decoder.decode(proc.stdout.read(), final=True)
        if rest:
            sink.write(rest)
    run = Run(kind, code, time.monotonic() - t0)
    run.slips = " ".join(out.read_text().split()).count("s after its splice time")
    if log.exists():
        a = subprocess.run(executor("analyze", str(log), "--json"), cwd=REPO,
                           capture_output=True, text=True, timeout=300)
        try:
            run.report = json.loads(a.stdout)
        except json.JSONDecodeError:
            run.note = (a.stderr.strip().splitlines() or ["analyze failed"])[-1]
        flight_log = read_log(log)
        if flight_log is not None:
            run.clock = heading_by_vehicle_clock(log, flight_log)
            run.replans = replans_of(flight_log)
    run.ends = {inst.vehicle_id: end_state(inst) for inst in fleet.instances}
    if run.report is None and not run.note:
        tail = out.read_text().strip().splitlines()
        run.note = tail[-1] if tail else "no output"
    return run


def fresh_batteries(fleet: Fleet) -> None:
    """A charged battery before each ArduCopter flight, as a crew swaps packs: SITL's battery
    model (BATT_MONITOR 4) empties after ~10 min of flying, and the preflight refuses below
    30 %. MAV_CMD_BATTERY_RESET (param1 battery mask 0xff, param2 100 %); PX4 SIH's battery
    refills itself on the ground, nothing to do."""
    if fleet.flavour != "ardupilot":
        return
    for inst in fleet.instances:
        conn = side_link(inst)
        for _ in range(3):
            conn.mav.command_long_send(inst.sysid, 1, mavutil.mavlink.MAV_CMD_BATTERY_RESET,
                                       0, 0xff, 100, 0, 0, 0, 0, 0)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0,
                                  condition="COMMAND_ACK.command == "
                                            f"{mavutil.mavlink.MAV_CMD_BATTERY_RESET}")
            if ack is not None:
                break
        else:
            console.print(f"[yellow]{inst.vehicle_id}: MAV_CMD_BATTERY_RESET not acknowledged[/]")


def needs_restart(fleet: Fleet, run: Run) -> bool:
    """Armed, airborne, unreachable, or a home-hold spec failed (landed off its home box)."""
    if not run.all_safe:
        return True
    specs = (run.report or {}).get("specs", {})
    return any(name.startswith("hm.") and (v.get("flown") is None or v["flown"] <= 0)
               for name, v in specs.items())


def refused_off_home(run: Run, out: Path) -> bool:
    """The preflight refused because a vehicle stands outside its home box (the previous
    landing drifted after the home-hold spec's window): a restart puts it home again."""
    return run.report is None and out.exists() and "outside its home box" in out.read_text()


def simulated_sensor_lost(run: Run, out: Path) -> str | None:
    """The autopilot's own words when the preflight refused because a simulated sensor
    stopped (seen once on PX4 SIH after six flights: ``MAG #0 failed: TIMEOUT``, then
    "Preflight Fail: No valid data from Compass 0" and no position estimate until the
    instance restarted), None otherwise. Any other refusal stands: it is what is measured."""
    if run.report is not None or not out.exists():
        return None
    for line in out.read_text().splitlines():
        if "Preflight Fail: No valid data from" in line:
            return line.split("]", 1)[-1].strip()
    return None


def disturbance(fleet: Fleet) -> Disturbance:
    """The push that forces a replan on the last vehicle (:class:`conformance_px4.Disturbance`)."""
    inst = fleet.instances[-1]
    return Disturbance(inst.vehicle_id, fleet.flavour,
                       lambda name, value: set_param(inst, name, value))


def fence_check(fleet: Fleet, plan: Path, log: Path) -> Run:
    """``fly --dry-run`` (preflight only: fence uploaded and enabled), then each vehicle's fence
    downloaded by the bench and compared with the workspace's corners."""
    run = fly(fleet, plan, log, "fence", extra=("--dry-run",))
    ws = fleet.mission.world.workspace
    origin = fleet.mission.world.origin
    corners = [enu_to_geodetic(origin, (x, y, 0.0))
               for x, y in ((ws.min[0], ws.min[1]), (ws.max[0], ws.min[1]),
                            (ws.max[0], ws.max[1]), (ws.min[0], ws.max[1]))]
    problems = []
    for inst in fleet.instances:
        try:
            items = download_fence(inst)
        except TimeoutError as e:
            problems.append(str(e))
            continue
        poly = [(lat, lon) for cmd, lat, lon in items
                if cmd == mavutil.mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION]
        ok = len(poly) == 4 and all(
            min(abs(lat - c.lat) + abs(lon - c.lon) for lat, lon in poly) < 1e-6
            for c in corners)
        if not ok:
            problems.append(f"{inst.vehicle_id}: fence {poly} ≠ workspace")
    run.note = "; ".join(problems) if problems else "fence read back = workspace on every vehicle"
    run.code = run.code if not problems else 1
    return run


def gate_check(fleet: Fleet, plan: Path, log: Path) -> Run:
    """A vehicle whose own speed limit is below the plan's: ``fly`` refuses (exit 2) naming
    the parameter; restored after."""
    inst = fleet.instances[0]
    name, low = ("MPC_XY_VEL_MAX", 0.5) if fleet.flavour == "px4" else ("WPNAV_SPEED", 50.0)
    before = set_param(inst, name, low)
    try:
        run = fly(fleet, plan, log, "gate", timeout=120.0)
    finally:
        if before is not None:
            set_param(inst, name, before)
    text = log.with_suffix(".out").read_text()
    named = name in text
    run.note = f"refused naming {name}" if run.code == 2 and named else \
        f"NOT refused as expected (exit {run.code}, {name} {'named' if named else 'not named'})"
    return run


# ---- main -----------------------------------------------------------------------------------

def flavour_mission(base: Path, flavour: str, fleet_urls: dict[str, tuple[str, int]],
                    out: Path, start_z: float | None = None) -> Path:
    """A copy of the mission for this flavour: autopilot, url and system id per vehicle;
    ``start_z``: every vehicle's first (and last) hover that high (m) instead
    (``--px4-start-z``, :mod:`conformance_px4`)."""
    data = yaml.safe_load(base.read_text())
    for v in data["vehicles"]:
        url, sysid = fleet_urls[v["id"]]
        v["url"], v["sysid"], v["autopilot"] = url, sysid, flavour
        if start_z is not None:
            v["start"] = [v["start"][0], v["start"][1], float(start_z)]
        if flavour == "ardupilot":
            v["drag_feedforward"] = 0.3  # ArduCopter's GUIDED controller leaves little lag
            # GUIDED clamps the rate feed-forward *and* its own heading correction together at
            # ATC_SLEW_YAW (60°/s stock, input_thrust_vector_heading_rad): a plan turning at
            # that rate leaves no room to win back a lag (measured: 26° behind). Plan at 3/4
            # of it, as a user of stock ArduCopter should.
            v.setdefault("limits", {})["yaw_rate"] = AP_PLAN_YAW_RATE
    path = out / f"mission-{flavour}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def run_flavour(flavour: str, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    base = load_mission(args.mission)
    defaults = [Path(p) for p in args.ardupilot_defaults] if args.ardupilot_defaults else []
    if flavour == "ardupilot" and not defaults:
        tree = Path(args.ardupilot).resolve().parents[3]
        defaults = [tree / "Tools" / "autotest" / "default_params" / "copter.parm"]
    px4_params = parse_params(getattr(args, "px4_param", None))
    fleet = Fleet(flavour, base, out, Path(args.px4) if args.px4 else None,
                  Path(args.ardupilot) if args.ardupilot else None, defaults, px4_params)
    mission_file = flavour_mission(Path(args.mission), flavour,
                                   {i.vehicle_id: (i.url, i.sysid) for i in fleet.instances},
                                   out, getattr(args, "px4_start_z", None)
                                   if flavour == "px4" else None)
    plan = out / f"plan-{flavour}.mcap"
    p = subprocess.run(executor("plan", str(mission_file), "-o", str(plan), "--quiet"),
                       cwd=REPO, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"conformance: planning failed: {p.stderr.strip() or p.stdout}")
    runs: list[Run] = []
    z = getattr(args, "px4_start_z", None)
    config = ((", ".join(f"{k} {v:g}" for k, v in px4_params.items()) or "stock parameters")
              + ("" if z is None else f"; start and end hover at {z:g} m")
              if flavour == "px4" else "copter defaults")
    console.print(f"[bold]{flavour}[/]: starting {len(fleet.instances)} instances ({config})")
    try:
        fleet.start()
        for k in range(args.flights):
            r = fly(fleet, plan, out / f"{flavour}-flight{k + 1}.mcap", f"flight {k + 1}")
            text = out / f"{flavour}-flight{k + 1}.out"
            lost = simulated_sensor_lost(r, text)
            if lost is not None:
                console.print(f"[yellow]flight {k + 1}: {lost} (a simulated sensor stopped): "
                              "restarting the instances and flying it again[/]")
            if lost is not None or refused_off_home(r, text):
                # the last landing drifted off home within its hold spec, or SITL lost a sensor
                fleet.restart()
                r = fly(fleet, plan, out / f"{flavour}-flight{k + 1}.mcap", f"flight {k + 1}")
            runs.append(r)
            console.print(table(flavour, [r]))
            if needs_restart(fleet, r):
                fleet.restart()
        if "ctrlc" not in args.skip:
            r = fly(fleet, plan, out / f"{flavour}-ctrlc.mcap", "ctrl-c 4 s", interrupt_at=4.0)
            runs.append(r)
            if needs_restart(fleet, r):
                fleet.restart()
        if "disturbance" not in args.skip:
            push = disturbance(fleet)
            log = out / f"{flavour}-disturbance.mcap"
            try:
                r = fly(fleet, plan, log, "disturbance", during=push)
            finally:
                push.restore()
            dev = None if push.applied_at is None else deviation_after(read_log(log),
                                                                       push.vehicle_id,
                                                                       push.applied_at)
            r.note = push.describe() + ("" if dev is None else f"; deviation ≤ {dev:.2f} m")
            runs.append(r)
            fleet.restart()  # the push leaves parameters and positions changed
        if "fence" not in args.skip:
            runs.append(fence_check(fleet, plan, out / f"{flavour}-fence.mcap"))
        if "gate" not in args.skip:
            runs.append(gate_check(fleet, plan, out / f"{flavour}-gate.mcap"))
    finally:
        fleet.stop()
    console.print(table(flavour, runs))
    for r in runs:
        if r.note:
            console.print(f"  {r.kind}: {r.note}")
    s = summary(flavour, runs)
    s["instance_starts"] = fleet.starts
    s["px4_params"] = px4_params if flavour == "px4" else {}
    s["px4_start_z"] = getattr(args, "px4_start_z", None) if flavour == "px4" else None
    return s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="conformance", description=__doc__.splitlines()[0])
    ap.add_argument("--px4", metavar="DIR", help="built PX4 SITL tree (build/px4_sitl_default)")
    ap.add_argument("--ardupilot", metavar="BIN", help="built arducopter binary")
    ap.add_argument("--px4-param", action="append", metavar="NAME=VALUE",
                    help="a PX4 parameter every instance starts with (repeatable)")
    ap.add_argument("--px4-start-z", type=float, metavar="M",
                    help="PX4 vehicles start and end their mission hovering this high")
    ap.add_argument("--ardupilot-defaults", action="append", metavar="FILE",
                    help="defaults file(s) (default: the tree's copter.parm)")
    ap.add_argument("--mission", default=str(REPO / "scenarios" / "wind_turbine.yaml"))
    ap.add_argument("--flights", type=int, default=10, help="normal flights per flavour")
    ap.add_argument("--skip", nargs="*", default=[],
                    choices=("ctrlc", "disturbance", "fence", "gate", "kill"))
    ap.add_argument("--agents", action="store_true", help="see bench/conformance_agents.py")
    ap.add_argument("--kill-station-at", type=float, default=8.0, metavar="S")
    ap.add_argument("--kill-policies", nargs="*", choices=("finish", "hold", "land"))
    ap.add_argument("--out", default=None, help="folder for logs (default: a new temp folder)")
    ap.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    ap.add_argument("--allow-network", action="store_true",
                    help="run outside a loopback-only network namespace")
    args = ap.parse_args(argv)
    if not args.px4 and not args.ardupilot:
        ap.error("give --px4 DIR and/or --ardupilot BIN")
    if args.px4 and not (Path(args.px4) / "build/px4_sitl_default/bin/px4").exists():
        ap.error(f"--px4: {args.px4}/build/px4_sitl_default/bin/px4 does not exist")
    try:
        parse_params(args.px4_param)
    except ValueError as e:
        ap.error(str(e))
    if args.ardupilot and not Path(args.ardupilot).is_file():
        ap.error(f"--ardupilot: {args.ardupilot} is not a file")
    if not args.allow_network and not loopback_only():
        ap.error("this network namespace has interfaces besides lo: run the bench under "
                 "`ip netns exec NAME` of a loopback-only namespace (see --help)")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="conformance-"))
    out.mkdir(parents=True, exist_ok=True)
    console.print(f"logs in {out}")
    if args.agents:  # the agents mode: bench/conformance_agents.py
        return __import__("conformance_agents").main_agents(args, out)
    results = []
    for flavour, given in (("px4", args.px4), ("ardupilot", args.ardupilot)):
        if given:
            results.append(run_flavour(flavour, args, out))
    for s in results:
        console.print(f"{s['flavour']}: {s['satisfied']}/{s['flights']} SATISFIED, heading "
                      f"median ≤ {_f(s['heading_median_deg_max'], '{:.1f}')}°, max ≤ "
                      f"{_f(s['heading_max_deg_max'], '{:.1f}')}° (by the vehicle's clock ≤ "
                      f"{_f(s['clock_heading_median_deg_max'], '{:.1f}')}° / "
                      f"{_f(s['clock_heading_max_deg_max'], '{:.1f}')}°), end states "
                      f"{'all disarmed on the ground' if s['all_end_states_safe'] else 'NOT SAFE'}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    ok = all(s["satisfied"] >= 0.9 * s["flights"] and s["all_end_states_safe"] for s in results)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
