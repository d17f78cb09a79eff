"""The agent-mode ground station's parts that need no command line: its side of the agents'
bus, the status line of every vehicle, a free rendezvous endpoint, the agents' log paths and
their slip reports. ``executor fly --agents`` / ``executor dry-run --agents`` themselves (the
flight, its printing and exit code) are :mod:`executor.cli.agent_mode`.

In agent mode ``--bus ENDPOINT`` is the rendezvous of the ground station and its agents
(peer mode: listened on if free, else joined; default ``tcp/127.0.0.1:7447``), and
``--session ID`` the session id the agents were started with (default a fresh one, printed).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from executor.agent.ground import GroundStation
from executor.bus.bus import Bus


def open_agent_bus(mission_name: str, endpoint: str | None, session: str,
                   security: Any = None) -> Bus:
    """The ground station's side of the agents' bus (peer, the rendezvous ``endpoint``)."""
    return Bus.open(mission_name, rendezvous=endpoint, security=security, session_id=session)


def status_line(gs: GroundStation) -> str:
    """``uav1 OFFBOARD armed (1.0, 2.0, 3.0) v2 | uav2 …`` from the agents' last statuses."""
    parts = []
    t = gs.mission_time()
    for vid in gs.vids:
        st = gs.statuses.get(vid)
        if st is None:
            parts.append(f"{vid} —")
            continue
        p = ", ".join("?" if not math.isfinite(c) else f"{c:.1f}" for c in st.position)
        parts.append(f"{vid} {st.mode} {'armed' if st.armed else 'disarmed'} ({p}) "
                     f"v{st.plan_version}")
    when = f"t={t:5.1f}s " if math.isfinite(t) else ""
    return when + " | ".join(parts)


def free_endpoint() -> str:
    """A loopback TCP endpoint free now (the kernel picks the port)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def agent_log_path(log_path: Path, vehicle: str) -> Path:
    """``flight.mcap`` → ``flight-agent-<vehicle>.mcap``."""
    return log_path.with_name(f"{log_path.stem}-agent-{vehicle}{log_path.suffix}")


def slipped_agents(specs: list[Any]) -> list[str]:
    """The agents whose own log says their simulator slipped behind its speed-up (the mock's
    SIM_SLIP STATUSTEXT, in the agent's MAVLink log): ``"uav2: …"`` each."""
    from executor.analysis.analysis import AnalysisError, analyze_file

    out = []
    for spec in specs:
        try:
            a = analyze_file(spec.log)
        except (AnalysisError, OSError, ValueError):
            continue
        out += [f"{vid}: {text}" for vid, text in sorted(a.slipped.items())]
    return out
