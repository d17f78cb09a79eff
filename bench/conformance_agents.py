"""The conformance bench's agents mode (``bench/conformance.py --agents``): the built-in plan
flown on real PX4 SIH / ArduCopter SITL by onboard agents, beside the same flight without them.

Per flavour, on the same instances (started as the normal mode starts them):

* ``--flights K`` pairs: a normal flight (``executor fly``, the station streams MAVLink), then
  the same plan through agents — one ``executor agent`` process per vehicle, its own MAVLink
  link to its autopilot (the URL the normal flight uses), and the station
  ``executor fly plan.mcap --agents`` on a loopback bus rendezvous, plans, splices and
  heartbeats signed with a fresh session key;
* one agents flight per ``--kill-policies`` (default: the mission's own) whose ground
  station is SIGKILLed ``--kill-station-at`` s into the mission (``--skip kill`` leaves them
  out), the plan's mission given that ``on_ground_link_loss`` policy: each agent must apply it
  (read from its own flight log: ``ground_link_lost``), every vehicle must end disarmed on
  the ground (read from the autopilot), and each agent's flight log must be readable
  (``executor analyze`` of it).

End states come from the autopilots' own telemetry on the bench's side link, as in the normal
mode: HEARTBEAT armed flag and mode, EXTENDED_SYS_STATE landed state. One table per flavour:
with/without agents, verdict, ρ, tracking median/max, replans, exit codes, end states.
"""

from __future__ import annotations

import argparse
import codecs
import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import conformance as C
from pymavlink import mavutil
from rich.table import Table

from executor.agent.launch import AgentProcesses, AgentSpec
from executor.agent.station import free_endpoint
from executor.bus.names import new_session_id
from planning.mission import load_mission
from vehicles.signing import write_key

STATION_START = "mission clock announced to the agents"


@dataclass
class AgentRun:
    """One flight through agents: the station's run and what each agent did."""

    run: C.Run
    agent_codes: dict[str, int | None] = field(default_factory=dict)
    agent_reports: dict[str, dict[str, Any] | None] = field(default_factory=dict)
    link_policies: dict[str, list[str]] = field(default_factory=dict)
    modes: dict[str, str] = field(default_factory=dict)
    killed_at: float | None = None
    policy: str | None = None  # the on_ground_link_loss policy of a killed station's flight


def mode_name(flavour: str, custom_mode: int | None) -> str:
    """The autopilot's mode from its HEARTBEAT custom_mode (PX4 main/sub mode; ArduCopter's
    mode number)."""
    if custom_mode is None:
        return "?"
    if flavour == "px4":
        return mavutil.interpret_px4_mode(mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                          custom_mode)
    return mavutil.mode_mapping_acm.get(custom_mode, str(custom_mode))  # number → name


def agent_log(log: Path, vid: str) -> Path:
    return log.with_name(f"{log.stem}-agent-{vid}{log.suffix}")


def _analyze(path: Path) -> dict[str, Any] | None:
    if not path.exists():
        return None
    a = subprocess.run(C.executor("analyze", str(path), "--json"), cwd=C.REPO,
                       capture_output=True, text=True, timeout=300)
    try:
        return json.loads(a.stdout)
    except json.JSONDecodeError:
        return None


def _link_policies(path: Path) -> list[str]:
    """The policies the agent's own log says it applied on a lost ground link."""
    from executor.log.flightlog import read_flight_log

    try:
        fl = read_flight_log(path)
    except Exception:  # noqa: BLE001 - an unreadable log is reported as such
        return ["log unreadable"]
    return [str(e.fields.get("policy", "?")) for e in fl.events_of("ground_link_lost")]


def fly_agents(fleet: C.Fleet, plan: Path, log: Path, kind: str, key: Path, *,
               kill_at: float | None = None, timeout: float = 360.0) -> AgentRun:
    """One flight of ``plan`` through one agent per instance (module docstring);
    ``kill_at``: SIGKILL the ground station that many seconds after it announced the mission
    start, then wait for the agents to land on their own."""
    out = log.with_suffix(".out")
    C.fresh_batteries(fleet)
    session, endpoint = new_session_id(), free_endpoint()
    agents_dir = log.with_name(f"{log.stem}-agents")
    agents_dir.mkdir(parents=True, exist_ok=True)
    specs = [AgentSpec(i.vehicle_id, i.url, agent_log(log, i.vehicle_id)) for i in fleet.instances]
    agents = AgentProcesses(specs, plan, session, endpoint, 1.0, output_dir=agents_dir,
                            session_key=key)
    cmd = C.executor("fly", str(plan), "--agents", "--bus", endpoint, "--session", session,
                     "--session-key", str(key), "--log", str(log), "--no-tui")
    t0 = time.monotonic()
    killed_at = None
    agents.start()
    try:
        with open(out, "w") as sink:
            proc = subprocess.Popen(cmd, cwd=C.REPO, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, start_new_session=True)
            assert proc.stdout is not None
            fd = proc.stdout.fileno()
            os.set_blocking(fd, False)
            decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
            buf, started = "", None
            while proc.poll() is None:
                try:
                    chunk = decoder.decode(os.read(fd, 65536))
                except BlockingIOError:
                    chunk = ""
                if chunk:
                    sink.write(chunk)
                    buf = (buf + chunk)[-4096:]
                    if started is None and STATION_START in buf:
                        started = time.monotonic()
                if kill_at is not None and started is not None and killed_at is None and \
                        time.monotonic() - started >= kill_at:
                    os.killpg(proc.pid, signal.SIGKILL)
                    killed_at = time.monotonic() - started
                    sink.write(f"\n[bench] ground station SIGKILLed {killed_at:.1f} s into "
                               "the mission\n")
                if time.monotonic() - t0 > timeout:
                    os.killpg(proc.pid, signal.SIGKILL)
                    break
                time.sleep(0.05)
            code = proc.wait()
            os.set_blocking(fd, True)
            rest = decoder.decode(proc.stdout.read(), final=True)
            if rest:
                sink.write(rest)
        # the agents end once their vehicle is down (after a kill: per the link-loss policy)
        left = max(30.0, timeout - (time.monotonic() - t0))
        codes = agents.wait(left)
    finally:
        agents.stop()
    run = C.Run(kind, code, time.monotonic() - t0)
    run.report = _analyze(log)
    if run.report is None:
        tail = out.read_text().strip().splitlines()
        run.note = tail[-1] if tail else "no output"
    ar = AgentRun(run, agent_codes=codes, killed_at=killed_at)
    for s in specs:
        ar.agent_reports[s.vehicle] = _analyze(s.log)
        ar.link_policies[s.vehicle] = _link_policies(s.log)
    run.ends = {}
    for inst in fleet.instances:
        end = C.end_state(inst)
        run.ends[inst.vehicle_id] = end
        ar.modes[inst.vehicle_id] = mode_name(fleet.flavour, end.mode)
    return ar


def with_policy(plan: Path, policy: str) -> Path:
    """A copy of ``plan`` whose mission says ``on_ground_link_loss: policy`` (the same
    trajectories; the agents and the station read the mission from it)."""
    from planning.plan_io import read_plan, write_plan

    p = read_plan(plan)
    if p.mission.safety.on_ground_link_loss == policy:
        return plan
    safety = p.mission.safety.model_copy(update={"on_ground_link_loss": policy})
    p.mission = p.mission.model_copy(update={"safety": safety})
    return write_plan(p, plan.with_name(f"{plan.stem}-{policy}{plan.suffix}"))


def normal_run(fleet: C.Fleet, plan: Path, log: Path, kind: str) -> AgentRun:
    r = C.fly(fleet, plan, log, kind)
    if C.refused_off_home(r, log.with_suffix(".out")):
        fleet.restart()
        r = C.fly(fleet, plan, log, kind)
    return AgentRun(r, modes={i.vehicle_id: mode_name(fleet.flavour, r.ends[i.vehicle_id].mode)
                              for i in fleet.instances if i.vehicle_id in r.ends})


def _track(rep: dict[str, Any]) -> str:
    vehicles = rep.get("vehicles", {})
    if not vehicles:
        return "–"
    return "/".join(C._f(max((v.get(k) or 0) for v in vehicles.values()), "{:.2f}")
                    for k in ("tracking_median", "tracking_max"))


def table(flavour: str, runs: list[AgentRun]) -> Table:
    t = Table(title=f"{flavour}: the built-in plan on real SITL, with and without agents")
    for col in ("run", "verdict", "ρ", "track med/max m", "replans", "exit", "agents' exits",
                "link-loss policy applied", "agents' own logs", "end states (autopilot)", "s"):
        t.add_column(col)
    for ar in runs:
        r = ar.run
        rep = r.report or {}
        ends = " ".join(f"{vid}:{e.short()}/{ar.modes.get(vid, '?')}"
                        for vid, e in r.ends.items())
        codes = ",".join(str(c) for c in ar.agent_codes.values()) or "–"
        pol = ",".join("/".join(p) or "–" for p in ar.link_policies.values()) or "–"
        logs = "–" if not ar.agent_reports else " ".join(
            f"{vid}:{(a or {}).get('verdict', 'UNREADABLE')}"
            for vid, a in ar.agent_reports.items())
        kind = r.kind + (f" (killed {ar.killed_at:.1f} s)" if ar.killed_at is not None else "")
        t.add_row(kind, rep.get("verdict", r.note[:40] or "–"), C._f(rep.get("robustness")),
                  _track(rep), str(len(rep.get("replans", []))), str(r.code), codes, pol,
                  logs, ends, f"{r.seconds:.0f}")
    return t


def summary(flavour: str, runs: list[AgentRun]) -> dict[str, Any]:
    def row(ar: AgentRun) -> dict[str, Any]:
        rep = ar.run.report or {}
        vs = rep.get("vehicles", {})
        return {"kind": ar.run.kind, "exit": ar.run.code, "seconds": ar.run.seconds,
                "verdict": rep.get("verdict"), "robustness": rep.get("robustness"),
                "tracking_median_max": max((v.get("tracking_median") or 0 for v in vs.values()),
                                           default=None),
                "tracking_max_max": max((v.get("tracking_max") or 0 for v in vs.values()),
                                        default=None),
                "replans": len(rep.get("replans", [])), "note": ar.run.note,
                "agent_exits": ar.agent_codes, "killed_at": ar.killed_at,
                "link_policies": ar.link_policies,
                "agent_verdicts": {k: (a or {}).get("verdict") for k, a in
                                   ar.agent_reports.items()},
                "ends": {k: e.short() for k, e in ar.run.ends.items()},
                "modes": ar.modes, "all_safe": ar.run.all_safe, "policy": ar.policy}
    rows = [row(ar) for ar in runs]
    plain = [r for r in rows if r["kind"].startswith("flight")]
    agents = [r for r in rows if r["kind"].startswith("agents flight")]
    kill = [r for r in rows if r["kind"].startswith("station killed")]
    same = len(plain) == len(agents) and all(
        a["verdict"] == b["verdict"] for a, b in zip(plain, agents, strict=True))
    kill_ok = all(r["all_safe"] and all(v is not None for v in r["agent_verdicts"].values())
                  and all(p == [r["policy"]] for p in r["link_policies"].values())
                  for r in kill)
    def sat(rows: list[dict[str, Any]]) -> str:
        return f"{sum(r['verdict'] == 'SATISFIED' for r in rows)}/{len(rows)}"

    return {"flavour": flavour, "policies": [r["policy"] for r in kill], "same_verdicts": same,
            "satisfied_without": sat(plain), "satisfied_with": sat(agents),
            "kill_ok": kill_ok if kill else None,
            "all_end_states_safe": all(r["all_safe"] for r in rows), "runs": rows}


def run_flavour(flavour: str, args: argparse.Namespace, out: Path,
                done: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """``--flights`` pairs (normal, agents), then the SIGKILLed station (module docstring);
    the summary so far is written to ``--json`` after every flight (with ``done``, the
    flavours before), so that a run cut short keeps what it measured."""
    base = load_mission(args.mission)
    defaults = [Path(p) for p in args.ardupilot_defaults] if args.ardupilot_defaults else []
    if flavour == "ardupilot" and not defaults:
        tree = Path(args.ardupilot).resolve().parents[3]
        defaults = [tree / "Tools" / "autotest" / "default_params" / "copter.parm"]
    fleet = C.Fleet(flavour, base, out, Path(args.px4) if args.px4 else None,
                    Path(args.ardupilot) if args.ardupilot else None, defaults)
    mission_file = C.flavour_mission(Path(args.mission), flavour,
                                     {i.vehicle_id: (i.url, i.sysid) for i in fleet.instances},
                                     out)
    plan = out / f"plan-{flavour}.mcap"
    p = subprocess.run(C.executor("plan", str(mission_file), "-o", str(plan), "--quiet"),
                       cwd=C.REPO, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"conformance: planning failed: {p.stderr.strip() or p.stdout}")
    key = out / f"session-{flavour}.key"
    if not key.exists():
        write_key(key)
    runs: list[AgentRun] = []
    C.console.print(f"[bold]{flavour}[/] (agents mode): starting {len(fleet.instances)} "
                    "instances")
    try:
        fleet.start()
        for k in range(args.flights):
            for kind, fly in ((f"flight {k + 1}", "normal"), (f"agents flight {k + 1}", "agents")):
                log = out / f"{flavour}-{kind.replace(' ', '')}.mcap"
                ar = normal_run(fleet, plan, log, kind) if fly == "normal" else \
                    fly_agents(fleet, plan, log, kind, key)
                runs.append(ar)
                C.console.print(table(flavour, [ar]))
                _partial(args, done, flavour, runs)
                if C.needs_restart(fleet, ar.run):
                    fleet.restart()
        for policy in ([] if "kill" in args.skip else
                       args.kill_policies or [base.safety.on_ground_link_loss]):
            ar = fly_agents(fleet, with_policy(plan, policy),
                            out / f"{flavour}-station-killed-{policy}.mcap",
                            f"station killed ({policy})", key, kill_at=args.kill_station_at)
            ar.policy = policy
            runs.append(ar)
            C.console.print(table(flavour, [ar]))
            _partial(args, done, flavour, runs)
            if C.needs_restart(fleet, ar.run):
                fleet.restart()
    finally:
        fleet.stop()
    C.console.print(table(flavour, runs))
    s = summary(flavour, runs)
    s["instance_starts"] = fleet.starts
    return s


def _partial(args: argparse.Namespace, done: list[dict[str, Any]] | None, flavour: str,
             runs: list[AgentRun]) -> None:
    if args.json:
        s = summary(flavour, runs)
        s["partial"] = True
        Path(args.json).write_text(json.dumps([*(done or []), s], indent=2))


def main_agents(args: argparse.Namespace, out: Path) -> int:
    """Every flavour given; exit 0 when the verdicts with and without agents are the same and
    every vehicle ended disarmed on the ground (after the kill too)."""
    results: list[dict[str, Any]] = []
    for f, given in (("px4", args.px4), ("ardupilot", args.ardupilot)):
        if given:
            results.append(run_flavour(f, args, out, results))
    for s in results:
        kill = {None: "not run", True: "every vehicle landed per policy "
                + ", ".join(s["policies"]),
                False: "NOT as the policy says"}[s["kill_ok"]]
        safe = "all disarmed on the ground" if s["all_end_states_safe"] else "NOT SAFE"
        same = "the same" if s["same_verdicts"] else "DIFFER"
        C.console.print(f"{s['flavour']}: verdicts with and without agents {same} "
                        f"(SATISFIED {s['satisfied_with']} with, {s['satisfied_without']} "
                        f"without); station killed: {kill}; end states {safe}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    ok = all(s["same_verdicts"] and s["kill_ok"] is not False and s["all_end_states_safe"]
             for s in results)
    return 0 if ok else 1
