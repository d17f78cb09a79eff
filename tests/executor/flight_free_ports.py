"""Free loopback ports for the flight tests (the OS's choice: two runs never collide)."""

from __future__ import annotations

import socket

from fly_support import SCENARIO
from ports import free_port

from executor.cli.commands.dry_run import free_ports
from planning.mission import Mission, load_mission


def free_tcp_port() -> int:
    return free_port(socket.SOCK_STREAM)


def mission_on_free_ports(autopilot: str | list[str] = "px4",
                          mission: Mission | None = None) -> Mission:
    """The wind-turbine mission (or ``mission``) with vehicle URLs on free loopback ports."""
    m = mission or load_mission(SCENARIO)
    ports = free_ports(len(m.vehicles))
    vehicles = []
    for i, v in enumerate(m.vehicles):
        ap = autopilot if isinstance(autopilot, str) else autopilot[i]
        changes: dict = {"url": f"udpin://127.0.0.1:{ports[i]}", "autopilot": ap,
                         "sysid": i + 1}
        if ap != v.autopilot:  # the scenario's drag feed-forward is PX4 SIH's
            from sitl_mock.config import default_quad

            changes["drag_feedforward"] = default_quad(ap).drag_xy
        vehicles.append(v.model_copy(update=changes))
    return m.model_copy(update={"vehicles": tuple(vehicles)})
