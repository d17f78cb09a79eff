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
    """A flight log (executor/log/flightlog.py format) in which every drone flew its plan exactly;
    ``backwards``: the executor clock of the states runs backwards half way through."""
    from executor.log.flightlog import FlightLogWriter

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


# ---- the cases, by command ----------------------------------------------------------------


def mission_cases(inp: Inputs, command: list[str], output_option: str | None = None,
                  extra: list[str] | None = None) -> list[Case]:
    """The mission-file cases of issue 12, for a command that reads a mission file (each case
    with its own output path after ``output_option``, which must not appear)."""
    extra = extra or []

    def case(name: str, file: str | Path, *names: str) -> Case:
        path = inp[file] if isinstance(file, str) else file
        argv = [*command, str(path), *extra]
        outputs = []
        if output_option:
            out = inp.out(f"{command[0]}-mission-{name}.mcap")
            argv += [output_option, str(out)]
            outputs.append(out)
        return Case(f"mission-{name}", argv, [str(path), *names], outputs)

    return [
        case("horizon-inf", "horizon-inf.yaml", "timing.horizon", "finite"),
        case("horizon-1e308", "horizon-1e308.yaml", "timing", "samples"),
        case("horizon-100000", "horizon-100000.yaml", "timing", "2,000,001"),
        case("horizon-3000-memory", "horizon-3000.yaml", "timing", "memory", "GiB"),
        case("ts-1e-6", "ts-1e-6.yaml", "timing.ts"),
        case("deep-nesting", "deep.yaml", "line", "nest"),
        case("deep-mapping", "deep-map.yaml", "nest"),
        case("random-bytes", "random.yaml", "UTF-8"),
        case("invalid-utf8", "latin1.yaml", "UTF-8"),
        case("utf16", "utf16.yaml", "UTF-16"),
        case("utf16-no-bom", "utf16-nobom.yaml", "UTF-8"),
        case("nul-byte", "nul.yaml", "character"),
        case("fifo", "fifo.yaml", "not a regular file"),
        case("directory", "a-dir", "directory"),
        case("size-50MB", "big.yaml", "bytes", "1 MiB"),
        case("duplicate-key", "dup-key.yaml", "timing.ts", "duplicate key"),
        case("duplicate-top-key", "dup-key-top.yaml", "name", "duplicate key"),
        case("workspace-inf", "ws-inf.yaml", "world.workspace.max[0]", "finite"),
        case("nan", "nan.yaml", "safety.separation", "finite"),
        case("vehicle-id", "bad-id.yaml", "vehicles[0].id", "uav/1*"),
        case("http-url", "http-url.yaml", "vehicles[0].url", "http"),
        case("broken-ipv6-url", "ipv6-url.yaml", "vehicles[0].url"),
        case("heading-degrees", "heading-90.yaml", "targets[0].heading", "radians"),
        case("start-on-floor", "floor-start.yaml", "vehicles[0].start", "floor", "z"),
        case("secret-in-mission", "secret-in-mission.yaml", "vehicles[0].signing_key"),
        case("alias-bomb", "bomb.yaml", "aliases"),
        case("not-a-mapping", "not-a-mapping.yaml", "mapping"),
        case("empty", "empty.yaml", "empty"),
        case("missing", inp.root / "nope.yaml", "no such file"),
    ]


# ---- plan ---------------------------------------------------------------------------------------


def plan_cases(inp: Inputs) -> list[Case]:
    m = str(inp.mission)

    def case(name: str, args: list[str], *names: str) -> Case:
        out = inp.out(f"plan-{name}.mcap")
        return Case(name, ["plan", m, "-o", str(out), *args], list(names), [out])

    return mission_cases(inp, ["plan"], "-o") + [
        Case("output-missing-folder", ["plan", m, "-o", "/proc/nope/plan.mcap"],
             ["/proc/nope/plan.mcap"]),
        Case("output-is-directory", ["plan", m, "-o", str(inp["a-dir"])],
             [str(inp["a-dir"]), "directory"], [inp["a-dir"]]),
        Case("output-device", ["plan", m, "-o", str(inp["full"])], [str(inp["full"])],
             [inp["full"]]),
        case("stop-at-nan", ["--stop-at", "nan"], "--stop-at"),
        case("stop-at-inf", ["--stop-at", "inf"], "--stop-at"),
        case("init-choice", ["--init", "bogus"], "--init"),
        case("weighted-and-unweighted", ["--weighted", "--unweighted"], "--unweighted",
             "--weighted"),
        case("unknown-option", ["--bogus"], "executor plan", "--bogus"),
        Case("bad-mission-keeps-existing-output",
             ["plan", str(inp["nan.yaml"]), "-o", str(inp["existing.txt"])],
             [str(inp["nan.yaml"]), "safety.separation"], [inp["existing.txt"]]),
        Case("verbose-after-command",
             ["plan", str(inp["nan.yaml"]), "-v", "-o", str(inp.out("plan-verbose.mcap"))],
             ["safety.separation"], [inp.out("plan-verbose.mcap")]),
    ]


# ---- analyze ------------------------------------------------------------------------------------


def analyze_cases(inp: Inputs) -> list[Case]:
    plots, html = inp.out("plots"), inp.out("report.html")
    f = str(inp.flight)
    return [
        Case("directory", ["analyze", str(inp["a-dir"])], [str(inp["a-dir"]), "directory"]),
        Case("fifo", ["analyze", str(inp["fifo.yaml"])],
             [str(inp["fifo.yaml"]), "not a regular file"]),
        Case("missing", ["analyze", str(inp.root / "nope.mcap")], ["nope.mcap", "no such file"]),
        Case("random-bytes", ["analyze", str(inp["random.yaml"]), "--plots", str(plots),
                              "--html", str(html)],
             [str(inp["random.yaml"]), "MCAP"], [plots, html, inp.out("report_figures")]),
        Case("mcap-garbage", ["analyze", str(inp["mcap-garbage.mcap"])],
             [str(inp["mcap-garbage.mcap"])]),
        Case("empty-file", ["analyze", str(inp["empty.yaml"])], [str(inp["empty.yaml"])]),
        Case("plots-is-a-file", ["analyze", f, "--plots", str(inp["existing.txt"])],
             ["--plots", str(inp["existing.txt"])], [inp["existing.txt"]]),
        Case("html-missing-folder", ["analyze", f, "--html", "/proc/nope/report.html"],
             ["--html", "/proc/nope/report.html"]),
        Case("html-is-directory", ["analyze", f, "--html", str(inp["a-dir"])],
             ["--html", str(inp["a-dir"])], [inp["a-dir"]]),
        Case("time-runs-backwards", ["analyze", str(inp["flight-backwards.mcap"])],
             [str(inp["flight-backwards.mcap"]), "time"]),
        Case("nan-position", ["analyze", str(inp["flight-nan.mcap"])],
             [str(inp["flight-nan.mcap"]), "position"]),
        Case("plan-invalid-mission", ["analyze", str(inp["plan-http-url.mcap"])],
             [str(inp["plan-http-url.mcap"]), "vehicles[0].url"]),
        Case("plan-deep-json", ["analyze", str(inp["plan-deep-json.mcap"])],
             [str(inp["plan-deep-json.mcap"])]),
        Case("unknown-option", ["analyze", f, "--bogus"], ["executor analyze", "--bogus"]),
    ]


def analyze_controls(inp: Inputs) -> list[Case]:
    """Valid files: analysed (exit 0 or 1), never refused as bad input."""
    return [Case("control-flight", ["analyze", str(inp.flight)], [], control=True),
            Case("control-plan", ["analyze", str(inp.plan), "--json"], [], control=True)]


# ---- fly and dry-run ----------------------------------------------------------------------------


def flight_option_cases(inp: Inputs, command: str) -> list[Case]:
    """Options shared by fly and dry-run (executor/cli/commands/fly.py add_flight_arguments)."""
    p = str(inp.plan)

    # a case accepted by mistake must not fly for long: fly gives up connecting after 1 s,
    # dry-run's mocks exit after 0.5 s of simulated time (neither changes what is checked)
    net = (["--connect-timeout", "1"] if command == "fly"
           else ["--mock-arg=--duration=0.5", "--connect-timeout", "1"])

    def case(name: str, args: list[str], *names: str) -> Case:
        log = inp.out(f"{command}-{name}.mcap")
        return Case(name, [command, p, "--log", str(log), *net, *args], list(names), [log])

    def plan_case(name: str, plan: Path | str, *names: str) -> Case:
        log = inp.out(f"{command}-{name}.mcap")
        return Case(name, [command, str(plan), "--log", str(log), *net], [*names], [log])

    return [
        case("min-battery-negative", ["--min-battery", "-5"], "--min-battery"),
        case("min-battery-500", ["--min-battery", "500"], "--min-battery"),
        case("max-loss-nan", ["--max-loss", "nan"], "--max-loss"),
        case("connect-timeout-negative", ["--connect-timeout", "-1"], "--connect-timeout"),
        case("connect-timeout-nan", ["--connect-timeout", "nan"], "--connect-timeout"),
        case("speedup-inf", ["--speedup", "inf"], "--speedup"),
        case("speedup-1e308", ["--speedup", "1e308"], "--speedup"),
        case("speedup-zero", ["--speedup", "0"], "--speedup"),
        case("lost-timeout-nan", ["--lost-timeout", "nan"], "--lost-timeout"),
        case("signing-key-missing", ["--signing-key", str(inp.root / "nope.key")],
             "--signing-key", "nope.key", "no such file"),
        case("signing-key-short", ["--signing-key", str(inp["short.key"])],
             str(inp["short.key"]), "64"),
        case("signing-key-not-hex", ["--signing-key", str(inp["nothex.key"])],
             str(inp["nothex.key"]), "hex"),
        case("unknown-option", ["--bogus"], f"executor {command}", "--bogus"),
        Case("log-is-directory", [command, p, "--log", str(inp["a-dir"])],
             ["--log", str(inp["a-dir"])], [inp["a-dir"]]),
        Case("log-missing-folder", [command, p, "--log", "/proc/nope/flight.mcap"],
             ["--log", "/proc/nope/flight.mcap"]),
        Case("log-device-full", [command, p, "--log", str(inp["full"])],
             ["--log", str(inp["full"])], [inp["full"]]),
        plan_case("plan-missing", inp.root / "nope.mcap", "nope.mcap", "no such file"),
        plan_case("plan-directory", inp["a-dir"], str(inp["a-dir"]), "directory"),
        plan_case("plan-fifo", inp["fifo.yaml"], str(inp["fifo.yaml"]), "not a regular file"),
        plan_case("plan-random-bytes", inp["random.yaml"], str(inp["random.yaml"]), "MCAP"),
        plan_case("plan-cut", inp["plan-cut.mcap"], str(inp["plan-cut.mcap"])),
        plan_case("plan-invalid-mission-url", inp["plan-http-url.mcap"],
                  str(inp["plan-http-url.mcap"]), "vehicles[0].url", "http"),
        plan_case("plan-deep-json", inp["plan-deep-json.mcap"], str(inp["plan-deep-json.mcap"])),
        plan_case("plan-infeasible", inp["plan-infeasible.mcap"],
                  str(inp["plan-infeasible.mcap"]), "feasible"),
        plan_case("plan-time-backwards", inp["plan-backwards.mcap"],
                  str(inp["plan-backwards.mcap"]), "uav1"),
        plan_case("plan-outside-workspace", inp["plan-outside.mcap"],
                  str(inp["plan-outside.mcap"]), "uav1", "workspace"),
        plan_case("plan-1e300", inp["plan-1e300.mcap"], str(inp["plan-1e300.mcap"]), "uav1"),
    ]


def fly_cases(inp: Inputs) -> list[Case]:
    p = str(inp.plan)

    def connect(name: str, value: str, *names: str) -> Case:
        log = inp.out(f"fly-connect-{name}.mcap")
        return Case(f"connect-{name}", ["fly", p, "--log", str(log), "--connect-timeout", "1",
                                          "--connect", value],
                    ["--connect", *names], [log])

    return flight_option_cases(inp, "fly") + [
        connect("broken-ipv6", "uav1=udpin://[::1:1", "uav1"),
        connect("http", "uav1=http://127.0.0.1:80", "http"),
        connect("unknown-vehicle", "uav9=udpin://127.0.0.1:14540", "uav9"),
        connect("no-equals", "udpin://127.0.0.1:14540", "ID=URL"),
        connect("bad-ipv4", "uav1=udpout://256.0.0.1:14550", "256.0.0.1"),
        connect("port-range", "uav1=udpin://127.0.0.1:70000", "uav1", "port"),
    ]


def dry_run_cases(inp: Inputs) -> list[Case]:
    log = inp.out("dry-run-mocks.mcap")
    p = str(inp.plan)

    net = ["--connect-timeout", "1"]

    def case(name: str, args: list[str], *names: str) -> Case:
        mocks = [] if name == "mock-arg-bogus" else ["--mock-arg=--duration=0.5"]
        return Case(name, ["dry-run", p, "--log", str(log), *net, *mocks, *args], list(names),
                    [log])

    # the plan-file reading cases go through fly's load_plan in both commands: once is enough
    same_as_fly = {"plan-missing", "plan-random-bytes", "plan-cut", "plan-deep-json",
                   "plan-invalid-mission-url", "signing-key-not-hex"}
    shared = [c for c in flight_option_cases(inp, "dry-run") if c.id not in same_as_fly]
    return shared + [
        case("faults-missing", ["--faults", str(inp.root / "nope.yaml")], "--faults",
             "nope.yaml"),
        case("faults-directory", ["--faults", str(inp["a-dir"])], "--faults",
             str(inp["a-dir"])),
        case("faults-fifo", ["--faults", str(inp["fifo.yaml"])], "--faults",
             str(inp["fifo.yaml"])),
        case("faults-garbage", ["--faults", str(inp["faults-garbage.yaml"])],
             str(inp["faults-garbage.yaml"])),
        case("faults-unknown-kind", ["--faults", f"uav1={inp['faults-unknown.yaml']}"],
             str(inp["faults-unknown.yaml"]), "meteor"),
        case("faults-unknown-vehicle", ["--faults", f"uav9={inp['faults-unknown.yaml']}"],
             "--faults", "uav9"),
        case("base-port-too-high", ["--base-port", "70000"], "--base-port"),
        case("base-port-privileged", ["--base-port", "80"], "--base-port"),
        case("mock-arg-bogus", ["--mock-arg=--bogus"], "--mock-arg", "--bogus"),
    ]


# ---- demo, sitl, bus, watch, keys ---------------------------------------------------------------


def demo_cases(inp: Inputs) -> list[Case]:
    def case(name: str, args: list[str], *names: str) -> Case:
        out = inp.out(f"demo-{name}")
        return Case(name, ["demo", "--out", str(out), *args], list(names), [out])

    return [
        Case("out-missing-folder", ["demo", "--out", "/proc/nope/demo"],
             ["--out", "/proc/nope/demo"]),
        Case("out-is-a-file", ["demo", "--out", str(inp["existing.txt"])],
             ["--out", str(inp["existing.txt"])], [inp["existing.txt"]]),
        case("speedup-inf", ["--speedup", "inf"], "--speedup"),
        case("speedup-zero", ["--speedup", "0"], "--speedup"),
        case("speedup-1e308", ["--speedup", "1e308"], "--speedup"),
        case("scenario-unknown", ["--scenario", "nope"], "nope", "scenario"),
        case("base-port-too-high", ["--base-port", "70000"], "--base-port"),
        Case("unknown-option", ["demo", "--bogus"], ["executor demo", "--bogus"]),
    ]


def sitl_cases(inp: Inputs) -> list[Case]:
    def case(name: str, args: list[str], *names: str) -> Case:
        return Case(name, ["sitl", *args], list(names))

    return [
        case("count-zero", ["--count", "0"], "--count"),
        case("count-huge", ["--count", "100000"], "--count"),
        case("count-text", ["--count", "three"], "--count"),
        case("speedup-1e308", ["--speedup", "1e308"], "--speedup"),
        case("speedup-inf", ["--speedup", "inf"], "--speedup"),
        case("speedup-zero", ["--speedup", "0"], "--speedup"),
        case("home-latitude", ["--home", "91,0,0"], "--home"),
        case("home-two-values", ["--home=-35.36,149.16"], "--home"),
        case("home-nan", ["--home", "nan,0,0"], "--home"),
        case("spacing-nan", ["--spacing", "nan"], "--spacing"),
        case("spacing-inf", ["--spacing", "inf"], "--spacing"),
        case("base-port-too-high", ["--base-port", "70000"], "--base-port"),
        case("base-port-no-room", ["--base-port", "65530", "--count", "3"], "--base-port"),
        case("faults-missing", ["--faults", str(inp.root / "nope.yaml")], "nope.yaml"),
        case("faults-garbage", ["--faults", str(inp["faults-garbage.yaml"])],
             str(inp["faults-garbage.yaml"])),
        case("faults-fifo", ["--faults", str(inp["fifo.yaml"])], str(inp["fifo.yaml"])),
        case("mission-invalid", ["--mission", str(inp["http-url.yaml"])],
             str(inp["http-url.yaml"]), "vehicles[0].url"),
        case("mission-fifo", ["--mission", str(inp["fifo.yaml"])], str(inp["fifo.yaml"]),
             "not a regular file"),
        case("signing-key-short", ["--signing-key", str(inp["short.key"])],
             str(inp["short.key"]), "64"),
        case("unknown-option", ["--bogus"], "executor sitl", "--bogus"),
    ]


def bus_cases(inp: Inputs) -> list[Case]:
    return [
        Case("listen-garbage", ["bus", "--listen", "garbage"], ["garbage"]),
        Case("listen-port-zero", ["bus", "--listen", "tcp/127.0.0.1:0"], ["--listen"]),
        Case("listen-port-range", ["bus", "--listen", "tcp/127.0.0.1:99999"], ["99999"]),
        Case("listen-broken-ipv6", ["bus", "--listen", "tcp/[::1:7447"], ["[::1:7447"]),
        Case("connect-garbage", ["bus", "--connect", "http://x"], ["http://x"]),
        Case("unknown-option", ["bus", "--bogus"], ["executor bus", "--bogus"]),
    ]


def watch_cases(inp: Inputs) -> list[Case]:
    quick = ["--once", "--duration", "1"]  # a case accepted by mistake ends by itself
    return [
        Case("duration-nan", ["watch", "--duration", "nan"], ["--duration"]),
        Case("duration-negative", ["watch", "--duration", "-1"], ["--duration"]),
        Case("duration-inf", ["watch", "--duration", "inf"], ["--duration"]),
        Case("events-negative", ["watch", *quick, "--events", "-1"], ["--events"]),
        Case("events-text", ["watch", *quick, "--events", "many"], ["--events"]),
        Case("bus-garbage", ["watch", *quick, "--bus", "garbage"], ["garbage"]),
        Case("mission-not-a-key", ["watch", *quick, "--mission", "a/b c"], ["--mission"]),
        Case("unknown-option", ["watch", "--bogus"], ["executor watch", "--bogus"]),
    ]


def keys_cases(inp: Inputs) -> list[Case]:
    existing = inp["existing.key"]
    return [
        Case("new-existing-file", ["keys", "new", str(existing)], [str(existing), "exists"],
             [existing]),
        Case("new-missing-folder", ["keys", "new", "/proc/nope/k.key"], ["/proc/nope/k.key"]),
        Case("new-directory", ["keys", "new", str(inp["a-dir"])], [str(inp["a-dir"])],
             [inp["a-dir"]]),
        Case("provision-http", ["keys", "provision", "--connect", "http://127.0.0.1:80",
                                "--key", str(existing)], ["--connect", "http"]),
        Case("provision-short-key", ["keys", "provision", "--connect",
                                     "udpin://127.0.0.1:14550", "--key", str(inp["short.key"])],
             [str(inp["short.key"]), "64"]),
        Case("provision-missing-key", ["keys", "provision", "--connect",
                                       "udpin://127.0.0.1:14550", "--key",
                                       str(inp.root / "nope.key")],
             ["nope.key", "no such file"]),
        Case("bus-existing-files", ["keys", "bus", str(inp["bus-keys"])],
             [str(inp["bus-keys"])], [inp["bus-keys"]]),
        Case("bus-missing-folder", ["keys", "bus", "/proc/nope/keys"], ["/proc/nope/keys"]),
    ]


def toplevel_cases(inp: Inputs) -> list[Case]:
    return [
        Case("unknown-command", ["nope"], ["executor", "nope"]),
        Case("unknown-option", ["--bogus"], ["executor", "--bogus"]),
        Case("verbose-then-unknown", ["-v", "nope"], ["nope"]),
    ]


GROUPS = {
    "toplevel": toplevel_cases, "plan": plan_cases, "analyze": analyze_cases,
    "analyze-controls": analyze_controls, "fly": fly_cases, "dry-run": dry_run_cases,
    "demo": demo_cases, "sitl": sitl_cases, "bus": bus_cases, "watch": watch_cases,
    "keys": keys_cases,
}


def case_ids(group: str) -> list[str]:
    """Case ids without building inputs (the builders only format paths)."""
    dummy = Inputs(root=Path("/corpus"), mission=Path("/corpus/mission.yaml"),
                   plan=Path("/corpus/plan.mcap"), flight=Path("/corpus/flight.mcap"),
                   files=_AnyPath(Path("/corpus")))
    return [c.id for c in GROUPS[group](dummy)]


class _AnyPath(dict):
    def __init__(self, root: Path) -> None:
        super().__init__()
        self.root = root

    def __missing__(self, key: str) -> Path:
        return self.root / key




def main() -> int:
    """``python tests/inputs/inputs_corpus.py [GROUP ...]``: run the corpus and print one line
    per case (PASS/FAIL, seconds, what breaks the contract), then the totals."""
    import argparse
    import tempfile

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("groups", nargs="*", metavar="GROUP", help=", ".join(GROUPS))
    args = parser.parse_args()
    unknown = [g for g in args.groups if g not in GROUPS]
    if unknown:
        parser.error(f"unknown group(s) {unknown}; choose from {', '.join(GROUPS)}")
    groups = args.groups or list(GROUPS)
    failed = total = 0
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="stlfleet-corpus-") as tmp:
        inputs = build_inputs(Path(tmp))
        for group in groups:
            for case_id, result in run_cases(GROUPS[group](inputs), inputs.root).items():
                problems = result.problems()
                total += 1
                failed += bool(problems)
                verdict = "FAIL" if problems else "pass"
                print(f"{verdict} {group:16s} {case_id:34s} {result.seconds:5.1f} s  "
                      f"{'; '.join(problems)[:160]}", flush=True)
    print(f"{total - failed}/{total} cases pass, {time.monotonic() - start:.1f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    sys.exit(main())
