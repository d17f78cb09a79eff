"""Bus messages from the vehicle layer's state, and the cross-check of a bus status against
this station's own MAVLink view of the vehicle."""

from __future__ import annotations

import logging
import math
from typing import Any

from executor.bus.messages import (
    Battery,
    LinkHealth,
    Progress,
    VehicleStatus,
)

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- producers


def _num(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def status_from_state(
    state: Any,
    *,
    t_mission: float | None,
    progress: Progress | None = None,
    plan_version: int = 0,
    wall_time: float | None = None,
) -> VehicleStatus:
    """A :class:`VehicleStatus` from a :class:`vehicles.state.VehicleState` (duck-typed).

    Converts the vehicle layer's units to the bus's: battery 0..1 -> %, link loss fraction ->
    %, TIMESYNC round trip ms -> s, infinite heartbeat age -> ``None``; an unknown position or
    velocity (frame origin not yet known) becomes ``[null, null, null]``.
    """
    nan3 = (math.nan, math.nan, math.nan)

    def vec(v: Any) -> tuple[float, float, float]:
        if v is None:
            return nan3
        x, y, z = (float(c) for c in v)
        return (x, y, z)

    remaining = _num(getattr(state, "battery_remaining", None))
    link = getattr(state, "link", None)
    if link is not None:
        loss = _num(getattr(link, "loss", None))
        latency_ms = _num(getattr(link, "latency_ms", None))
        bus_link = LinkHealth(
            heartbeat_age_s=_num(getattr(link, "heartbeat_age", None)),
            loss_pct=None if loss is None else 100.0 * loss,
            latency_s=None if latency_ms is None else latency_ms / 1000.0,
            connected=getattr(link, "connected", None),
        )
    else:
        bus_link = LinkHealth()
    attitude = getattr(state, "attitude", None)
    landed = getattr(state, "landed", None)
    return VehicleStatus(
        vehicle=state.vehicle_id,
        t_mission=t_mission,
        position=vec(getattr(state, "position", None)),
        velocity=vec(getattr(state, "velocity", None)),
        mode=str(getattr(state, "mode", "") or ""),
        armed=bool(getattr(state, "armed", False)),
        yaw=_num(getattr(attitude, "yaw", None)) if attitude is not None else None,
        battery=Battery(
            voltage_v=_num(getattr(state, "battery_voltage", None)),
            remaining_pct=None if remaining is None else 100.0 * remaining,
        ),
        link=bus_link,
        progress=progress or Progress(),
        plan_version=int(plan_version),
        landed=getattr(landed, "name", None if landed is None else str(landed)),
        wall_time=wall_time,
    )


def status_contradicts(
    status: VehicleStatus,
    state: Any,
    *,
    tolerance_m: float = 1.0,
    dt_s: float = 0.0,
    check_mode: bool = False,
) -> str | None:
    """Why a bus ``status`` cannot describe ``state`` (this station's own MAVLink telemetry of
    the vehicle, a :class:`vehicles.state.VehicleState`, duck-typed), or ``None``.

    Checked, where both sides know the value: the vehicle id; ``armed``; the landed state
    (``ON_GROUND`` vs ``IN_AIR`` only: the transitions are legitimately racy); the position:
    ``|p_bus - p_link| > tolerance_m + v_max·|dt_s|`` with ``v_max`` the larger of the two
    speeds and ``dt_s`` the difference of their sample times [s]; with ``check_mode`` the
    flight mode name. A monitor logs and ignores a status for which this returns a reason.
    """
    vid = getattr(state, "vehicle_id", None)
    if vid is not None and vid != status.vehicle:
        return f"vehicle: bus {status.vehicle!r}, link {vid!r}"
    armed = getattr(state, "armed", None)
    if isinstance(armed, bool) and armed != status.armed:
        return f"armed: bus {status.armed}, link {armed}"
    landed = getattr(state, "landed", None)
    landed = getattr(landed, "name", None if landed is None else str(landed))
    firm = ("ON_GROUND", "IN_AIR")
    if landed in firm and status.landed in firm and landed != status.landed:
        return f"landed: bus {status.landed}, link {landed}"
    if check_mode:
        mode = getattr(state, "mode", None)
        if mode and status.mode and str(mode) != status.mode:
            return f"mode: bus {status.mode}, link {mode}"
    p_link = getattr(state, "position", None)
    if p_link is not None:
        try:
            pl = [float(c) for c in p_link]
        except (TypeError, ValueError):
            pl = []
        pb = list(status.position)
        if len(pl) == 3 and all(map(math.isfinite, pl + pb)):
            v_link = getattr(state, "velocity", None)
            speeds = [status.speed] if math.isfinite(status.speed) else []
            if v_link is not None:
                try:
                    s_link = math.sqrt(sum(float(c) ** 2 for c in v_link))
                    if math.isfinite(s_link):
                        speeds.append(s_link)
                except (TypeError, ValueError):
                    pass
            allowed = tolerance_m + (max(speeds) if speeds else 0.0) * abs(dt_s)
            err = math.dist(pb, pl)
            if err > allowed:
                return f"position: bus {err:.2f} m from the link (allowed {allowed:.2f} m)"
    return None
