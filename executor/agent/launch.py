"""Starting onboard agents as processes on this machine (``executor dry-run --agents``, the
tests, ``bench/agents_bench.py``): one ``python -m executor agent`` per vehicle."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class AgentSpec:
    """One agent to start: its vehicle, autopilot link and flight log."""

    vehicle: str
    autopilot: str
    log: Path
    extra: list[str] = field(default_factory=list)


def agent_command(spec: AgentSpec, mission: str | Path, session: str, bus: str | None,
                  speedup: float, station: str | None = None,
                  session_key: str | Path | None = None) -> list[str]:
    """The ``executor agent`` command line of ``spec``."""
    cmd = [sys.executable, "-m", "executor", "agent", "--vehicle", spec.vehicle,
           "--autopilot", spec.autopilot, "--mission", str(mission), "--session", session,
           "--speedup", f"{speedup:g}", "--log", str(spec.log)]
    if bus:
        cmd += ["--bus", bus]
    if station:
        cmd += ["--station", station]
    if session_key:
        cmd += ["--session-key", str(session_key)]
    return cmd + list(spec.extra)


class AgentProcesses:
    """The agents' processes: started with SIGINT blocked (the terminal's Ctrl-C is the ground
    station's; an agent lands on SIGTERM), their output to ``output_dir`` (or discarded)."""

    def __init__(self, specs: Sequence[AgentSpec], mission: str | Path, session: str,
                 bus: str | None, speedup: float, *, station: str | None = None,
                 output_dir: str | Path | None = None,
                 session_key: str | Path | None = None) -> None:
        self.specs = list(specs)
        self.commands = [agent_command(s, mission, session, bus, speedup, station, session_key)
                         for s in self.specs]
        self.output_dir = Path(output_dir) if output_dir else None
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._files: list[object] = []

    def start(self) -> AgentProcesses:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"]
                                    if env.get("PYTHONPATH") else "")
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            for spec, cmd in zip(self.specs, self.commands, strict=True):
                if self.output_dir is not None:
                    out = open(self.output_dir / f"agent-{spec.vehicle}.txt", "wb")  # noqa: SIM115
                    self._files.append(out)
                else:
                    out = subprocess.DEVNULL  # type: ignore[assignment]
                self.procs[spec.vehicle] = subprocess.Popen(
                    cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                    env=env, start_new_session=True)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        return self

    def pids(self) -> dict[str, int]:
        return {vid: p.pid for vid, p in self.procs.items()}

    def wait(self, timeout: float) -> dict[str, int | None]:
        """Each agent's exit code (None: still running after ``timeout`` s in all)."""
        import time

        deadline = time.monotonic() + timeout
        out: dict[str, int | None] = {}
        for vid, p in self.procs.items():
            try:
                out[vid] = p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                out[vid] = None
        return out

    def stop(self, timeout: float = 10.0) -> None:
        """SIGTERM (the agent lands and exits), then SIGKILL after ``timeout`` s."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        codes = self.wait(timeout)
        for vid, code in codes.items():
            if code is None:
                self.procs[vid].kill()
                self.procs[vid].wait(timeout=5.0)
        for f in self._files:
            f.close()  # type: ignore[attr-defined]
        self._files.clear()

    def output(self, vehicle: str) -> str:
        if self.output_dir is None:
            return ""
        try:
            return (self.output_dir / f"agent-{vehicle}.txt").read_text(errors="replace")
        except OSError:
            return ""
