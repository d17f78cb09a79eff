"""The bad-input corpus of issue 12: generated inputs run through the real CLI in subprocesses.

Every case is one ``executor …`` command line that must be refused as the README says: exit code
2, exactly one non-empty line on stderr naming the file or option and the field (the case's
``names``, matched case-insensitively), nothing on stdout, no traceback anywhere, within a
timeout and an address-space limit (RLIMIT_AS), and nothing created or changed at the case's
output paths. No case writes outside its temporary folder (a device to write to is a node
made there, never ``/dev/full``: an unfixed command that renames over its output would replace
it). Nothing big is kept in git: the inputs (a 50 MB mission, random bytes, FIFOs,
damaged plans and flight logs) are generated in a temporary folder by :func:`build_inputs`.
No case plans or flies for real: each one is invalid before any long work may start.

:func:`run_cases` runs a group of cases in parallel (threads, each waiting on one child in its
own process group, killed as a group on timeout so no mock or router survives).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import re
import resource
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ADDRESS_SPACE_LIMIT = 2 << 30  # bytes per child: every refusal fits well below
FILE_SIZE_LIMIT = 64 << 20  # RLIMIT_FSIZE: a runaway writer is stopped
TIMEOUT_S = 30.0  # per case; a refusal takes well under a second of CPU
WORKERS = max(2, min(4, (os.cpu_count() or 2) + 1))


@dataclass
class Case:
    """One command line that must be refused (or, for a control, must not be: ``exit_code``)."""

    id: str
    argv: list[str]
    names: list[str]  # substrings the stderr line must contain (file/option, field, problem)
    outputs: list[Path] = field(default_factory=list)  # must not appear (or must stay unchanged)
    exit_code: int = 2
    control: bool = False  # a valid input: only checks that it is *not* refused as bad input
    stdin: bytes | None = None


@dataclass
class Result:
    case: Case
    returncode: int | None
    stdout: str
    stderr: str
    seconds: float
    timed_out: bool
    before: dict[str, str | None]
    after: dict[str, str | None]

    def problems(self) -> list[str]:
        """What breaks the contract (empty: the case passes)."""
        c = self.case
        out: list[str] = []
        if self.timed_out:
            return [f"did not finish within {TIMEOUT_S:g} s (hang or long work)"]
        for stream, text in (("stderr", self.stderr), ("stdout", self.stdout)):
            if "Traceback (most recent call last)" in text:
                out.append(f"traceback on {stream}")
        if c.control:
            if self.returncode == 2:
                out.append(f"valid input refused as bad input: {self.stderr.strip()[:300]}")
            return out
        if self.returncode != c.exit_code:
            out.append(f"exit code {self.returncode}, expected {c.exit_code}")
        lines = [line for line in _plain(self.stderr).splitlines() if line.strip()]
        if len(lines) != 1:
            out.append(f"{len(lines)} lines on stderr, expected 1")
        text = " ".join(lines).lower()
        missing = [n for n in c.names if n.lower() not in text]
        if missing:
            out.append(f"stderr does not name {missing}")
        if self.stdout.strip():
            out.append(f"stdout not empty: {self.stdout.strip()[:200]!r}")
        for path, digest in self.after.items():
            if digest != self.before[path]:
                out.append(f"output {path} was " + ("created" if self.before[path] is None
                                                     else "changed"))
        return out

    def describe(self) -> str:
        return (f"$ executor {' '.join(self.case.argv)}\nexit {self.returncode} in "
                f"{self.seconds:.1f} s\n--- stderr\n{self.stderr[-2000:]}\n--- stdout\n"
                f"{self.stdout[-1000:]}")


def _plain(text: str) -> str:
    return re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text)


def _digest(path: Path) -> str | None:
    """A fingerprint of what is at ``path`` (None: nothing there)."""
    if not os.path.lexists(path):
        return None
    if path.is_dir():
        return "dir:" + ",".join(sorted(p.name for p in path.iterdir()))
    if not path.is_file():
        return "special"
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _limits() -> None:  # in the child, before exec
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_LIMIT, ADDRESS_SPACE_LIMIT))
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_SIZE_LIMIT, FILE_SIZE_LIMIT))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def run_case(case: Case, cwd: Path) -> Result:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHONWARNINGS", "FORCE_COLOR", "COLUMNS"))}
    env.update(NO_COLOR="1", TERM="dumb", PYTHONDONTWRITEBYTECODE="1")
    before = {str(p): _digest(p) for p in case.outputs}
    start = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "executor", *case.argv], cwd=cwd, env=env,
        stdin=subprocess.PIPE if case.stdin is not None else subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=_limits,
        start_new_session=True)
    timed_out = False
    try:
        out, err = proc.communicate(case.stdin, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        timed_out = True
        _kill_group(proc.pid)
        out, err = proc.communicate()
    finally:
        _kill_group(proc.pid)  # whatever it started (mocks, routers) goes with it
    seconds = time.monotonic() - start
    after = {str(p): _digest(p) for p in case.outputs}
    return Result(case, proc.returncode, out.decode(errors="replace"),
                  err.decode(errors="replace"), seconds, timed_out, before, after)


def _kill_group(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def run_cases(cases: list[Case], cwd: Path) -> dict[str, Result]:
    with ThreadPoolExecutor(max_workers=WORKERS) as pool:
        results = list(pool.map(lambda c: run_case(c, cwd), cases))
    return {r.case.id: r for r in results}


# ---- inputs --------------------------------------------------------------------------------------


def scenario_text() -> str:
    from planning.mission import builtin_scenario

    return builtin_scenario("wind_turbine").read_text()


def _mission_dict() -> dict[str, Any]:
    return yaml.safe_load(scenario_text())


def hover_plan() -> Any:
    """A plan file's worth of data without planning: every drone hovers at its start."""
    from planning.mission import mission_from_dict
    from planning.trajectory import Plan, VehicleTrajectory

    mission = mission_from_dict(_mission_dict(), "corpus")
    n = mission.timing.steps
    t = np.arange(n + 1) * mission.ts
    trajectories = {}
    for v in mission.vehicles:
        p = np.repeat(np.asarray(v.start, float)[None, :], n + 1, axis=0)
        trajectories[v.id] = VehicleTrajectory(v.id, t, p, np.zeros_like(p), np.zeros_like(p),
                                               np.zeros(n + 1))
    return Plan(mission=mission, trajectories=trajectories, feasible=True, robustness=0.1,
                specs={})


def plan_messages(plan: Any) -> dict[str, Any]:
    """The JSON bodies of a plan file, by topic (see planning/plan_io.py)."""
    from planning.mission import mission_to_dict
    from planning.plan_io import MISSION_TOPIC, PLAN_TOPIC, TRAJECTORY_PREFIX, plan_report

    out: dict[str, Any] = {MISSION_TOPIC: mission_to_dict(plan.mission),
                           PLAN_TOPIC: plan_report(plan)}
    for vid, tr in plan.trajectories.items():
        out[TRAJECTORY_PREFIX + vid] = {"t": tr.t.tolist(), "p": tr.p.tolist(),
                                        "v": tr.v.tolist(), "a": tr.a.tolist(),
                                        "yaw": tr.yaw.tolist()}
    return out


def write_json_mcap(path: Path, messages: dict[str, Any], raw: dict[str, bytes] | None = None,
                    profile: str = "") -> Path:
    """An MCAP file of JSON channels (bodies from ``messages``, or raw bytes from ``raw``)."""
    from mcap.writer import Writer

    raw = raw or {}
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile=profile, library="stlfleet-corpus")
        schema = writer.register_schema(name="corpus", encoding="jsonschema",
                                        data=b'{"type": "object"}')
        for topic in list(messages) + [t for t in raw if t not in messages]:
            channel = writer.register_channel(topic=topic, message_encoding="json",
                                              schema_id=schema)
            data = raw[topic] if topic in raw else json.dumps(messages[topic]).encode()
            writer.add_message(channel_id=channel, log_time=0, publish_time=0, data=data)
        writer.finish()
    return path


def write_flight_log(path: Path, plan: Any, *, backwards: bool = False,
                     nan_position: bool = False) -> Path:
    """A flight log (executor/flightlog.py format) in which every drone flew its plan exactly;
    ``backwards``: the executor clock of the states runs backwards half way through."""
    from executor.flightlog import FlightLogWriter

    log = FlightLogWriter(path)
    try:
        log.meta(mission=plan.mission.name, vehicles=plan.mission.vehicle_ids,
                 ts=plan.mission.ts, speedup=1.0)
        log.plan(plan)
        log.event("mission_start", "mission clock started", t_mission=0.0, clock_offset=0.0,
                  ts=plan.mission.ts, start_tick=0)
        for vid, tr in plan.trajectories.items():
            times = tr.t.copy()
            if backwards:
                half = len(times) // 2
                times[half:] = times[half] - (times[half:] - times[half]) - 1.0
            for k in range(len(times)):
                position = tr.p[k].tolist()
                if nan_position and k == len(times) // 3:
                    position = [math.nan, 0.0, 1.0]
                log.write_json(f"/vehicles/{vid}/state", "stlfleet.VehicleState", {
                    "t": float(times[k]), "position": position, "velocity": tr.v[k].tolist(),
                    "yaw": float(tr.yaw[k]), "mode": "OFFBOARD", "armed": True,
                    "offboard": True, "landed": False})
        log.event("mission_end", "mission clock ended", t_mission=float(plan.mission.horizon))
    finally:
        log.close()
    return path


@dataclass
class Inputs:
    """Paths of the generated inputs (all in ``root``)."""

    root: Path
    mission: Path
    plan: Path
    flight: Path
    files: dict[str, Path] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Path:
        return self.files[name]

    def out(self, name: str) -> Path:
        """An output path for a case (not created)."""
        return self.root / "out" / name


def build_inputs(root: Path) -> Inputs:
    """Generate every input of the corpus in ``root`` (about 60 MB, removed with it)."""
    from planning.plan_io import MISSION_TOPIC, PLAN_TOPIC, TRAJECTORY_PREFIX, write_plan

    root.mkdir(parents=True, exist_ok=True)
    (root / "out").mkdir(exist_ok=True)
    base = scenario_text()
    files: dict[str, Path] = {}

    def text(name: str, content: str | bytes) -> Path:
        path = root / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
        files[name] = path
        return path

    def edited(name: str, edit: Callable[[dict], Any]) -> Path:
        data = _mission_dict()
        edit(data)
        return text(name, yaml.safe_dump(data, sort_keys=False))

    mission = text("mission.yaml", base)
    # -- missions (issue 12)
    text("horizon-inf.yaml", base.replace("horizon: 13.0", "horizon: .inf"))
    text("horizon-1e308.yaml", base.replace("horizon: 13.0", "horizon: 1e308"))
    text("horizon-100000.yaml", base.replace("horizon: 13.0", "horizon: 100000"))
    text("horizon-3000.yaml", base.replace("horizon: 13.0", "horizon: 3000"))
    text("ts-1e-6.yaml", base.replace("ts: 0.05", "ts: 0.000001"))
    text("deep.yaml", "name: deep\nworld: " + "[" * 100_000 + "]" * 100_000 + "\n")
    text("deep-map.yaml", "name: deep\nworld: " + "{a: " * 600 + "1" + "}" * 600 + "\n")
    text("random.yaml", np.random.default_rng(12).bytes(64 * 1024))
    text("latin1.yaml", base.replace("Compact mock-up", "Compact mock-up (café)")
         .encode("latin-1", errors="replace"))
    text("utf16.yaml", base.encode("utf-16"))
    text("utf16-nobom.yaml", base.encode("utf-16-le"))
    text("nul.yaml", base.replace("Compact", "Com\x00pact"))
    text("dup-key.yaml", base.replace("timing: {ts: 0.05,", "timing: {ts: 0.05, ts: 0.1,"))
    text("dup-key-top.yaml", base.replace("name: wind_turbine\n",
                                          "name: wind_turbine\nname: other\n"))
    text("ws-inf.yaml", base.replace("max: [4.0, 3.5, 6.0]", "max: [.inf, 3.5, 6.0]"))
    text("nan.yaml", base.replace("separation: 1.0", "separation: .nan"))
    text("bad-id.yaml", base.replace("id: uav1", "id: uav/1*"))
    text("http-url.yaml", base.replace("udpin://127.0.0.1:14540", "http://127.0.0.1:14540"))
    text("ipv6-url.yaml", base.replace("udpin://127.0.0.1:14540", "udpin://[::1:1"))
    text("heading-90.yaml", base.replace("heading: -1.571}", "heading: 90}", 1))
    edited("floor-start.yaml", lambda d: d["vehicles"][0].update(start=[-1.2, 2.2, 0.0]))
    edited("secret-in-mission.yaml", lambda d: d["vehicles"][0].update(signing_key="ab" * 32))
    text("bomb.yaml", "a: &a [" + ",".join(["x"] * 10) + "]\n" + "".join(
        f"{c}: &{c} [" + ",".join([f"*{p}"] * 10) + "]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)) + "name: *i\n")
    text("not-a-mapping.yaml", "- 1\n- 2\n")
    text("empty.yaml", "")
    with (root / "big.yaml").open("w") as f:  # a 50 MB description, as in the issue
        f.write("name: big\ndescription: ")
        chunk = "lorem ipsum dolor sit amet " * 4000
        while f.tell() < 50 * 1024 * 1024:
            f.write(chunk)
        f.write("\n")
    files["big.yaml"] = root / "big.yaml"
    os.mkfifo(root / "fifo.yaml")
    files["fifo.yaml"] = root / "fifo.yaml"
    # a device to write to, like /dev/full (ENOSPC on every write), but our own: an unfixed
    # command that replaces its output with a rename must never replace a real /dev node
    try:
        os.mknod(root / "full", 0o666 | stat.S_IFCHR, os.makedev(1, 7))
    except OSError:
        os.mkfifo(root / "full")
    files["full"] = root / "full"
    (root / "a-dir").mkdir()
    files["a-dir"] = root / "a-dir"
    (root / "a-dir" / "keep.txt").write_text("keep\n")
    # -- plans
    plan = hover_plan()
    plan_path = write_plan(plan, root / "plan.mcap")
    files["plan.mcap"] = plan_path
    good = plan_messages(plan)

    def bad_plan(name: str, edit: Callable[[dict[str, Any]], Any],
                 raw: dict[str, bytes] | None = None) -> Path:
        messages = copy.deepcopy(good)
        edit(messages)
        files[name] = write_json_mcap(root / name, messages, raw)
        return files[name]

    first = TRAJECTORY_PREFIX + plan.mission.vehicle_ids[0]

    def shift(messages: dict[str, Any], dz: float) -> None:
        messages[first]["p"] = [[x, y, z + dz] for x, y, z in messages[first]["p"]]

    bad_plan("plan-http-url.mcap", lambda m: m[MISSION_TOPIC]["vehicles"][0].update(
        url="http://127.0.0.1:14540"))
    bad_plan("plan-infeasible.mcap", lambda m: m[PLAN_TOPIC].update(feasible=False))
    bad_plan("plan-backwards.mcap", lambda m: m[first].update(t=m[first]["t"][::-1]))
    bad_plan("plan-outside.mcap", lambda m: shift(m, 500.0))
    bad_plan("plan-1e300.mcap", lambda m: shift(m, 1e300))
    bad_plan("plan-deep-json.mcap", lambda m: None,
             raw={MISSION_TOPIC: b"[" * 200_000 + b"]" * 200_000})
    files["plan-cut.mcap"] = root / "plan-cut.mcap"
    data = plan_path.read_bytes()
    files["plan-cut.mcap"].write_bytes(data[: len(data) // 2])
    text("mcap-garbage.mcap", b"\x89MCAP0\r\n" + np.random.default_rng(3).bytes(4096))
    # -- flight logs
    flight = write_flight_log(root / "flight.mcap", plan)
    files["flight.mcap"] = flight
    files["flight-backwards.mcap"] = write_flight_log(root / "flight-backwards.mcap", plan,
                                                      backwards=True)
    files["flight-nan.mcap"] = write_flight_log(root / "flight-nan.mcap", plan,
                                                nan_position=True)
    # -- fault files, keys
    text("faults-garbage.yaml", "events: [{at: x, kind: nope}\n")
    text("faults-unknown.yaml", "clock: arming\nevents:\n  - {at: 1.0, kind: meteor}\n")
    text("short.key", "ab" * 31 + "\n")  # K1: 64 hex characters, here 62
    text("nothex.key", "zz" * 32 + "\n")
    text("existing.key", "0123456789abcdef" * 4 + "\n")
    text("existing.txt", "do not touch\n")
    (root / "bus-keys").mkdir()
    (root / "bus-keys" / "ca.pem").write_text("existing\n")
    files["bus-keys"] = root / "bus-keys"
    return Inputs(root=root, mission=mission, plan=plan_path, flight=flight, files=files)
