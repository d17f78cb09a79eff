"""What a ground station and its onboard agents say to each other on the bus (docs/agents.md).

Keys (``executor.bus`` streams, nothing new on the wire besides two event kinds):

==========================================  ================================================
``stlfleet/<m>/<vehicle>/plan``             ground → agent: ``stlfleet.plan/1`` with
                                            ``plan_version``, ``mission_digest`` and, for a
                                            splice, ``splice_from`` (mission time)
``stlfleet/<m>/<vehicle>/events``           agent → ground: ``plan_ack``
                                            (:class:`executor.bus.messages.PlanAck`), holds,
                                            link loss, the agent's flight events
``stlfleet/<m>/<vehicle>/status``           agent → everyone: its own telemetry
``stlfleet/<m>/fleet.all/events``           ground → agents: ``ground_heartbeat``
                                            (:class:`executor.bus.messages.GroundHeartbeat`)
==========================================  ================================================

Every message carries the ground station's session id; an agent accepts plans and heartbeats
only with the session (and, if given, the station) it was started with, and statuses of its
neighbours only from their agents (station ``agent-<vehicle>``) of the same session.
"""

from __future__ import annotations

import hashlib
import json
import statistics
import threading
from collections import deque
from typing import Any

from executor.bus.names import FLEET

AGENT_STATION_PREFIX = "agent-"
FLEET_KEY = FLEET

# event kinds an agent publishes on its vehicle's events key
READY = "agent_ready"  # at its first sample, waiting for the mission start
HOLD = "separation_hold"
RESUME = "separation_resume"
LINK_LOST = "ground_link_lost"
LINK_RESTORED = "ground_link_restored"
FLIGHT_EVENT = "agent_flight"  # one of its flight's own events (data: kind, text)
DONE = "agent_done"  # its flight is over (data: ok, on_ground)


def agent_station(vehicle_id: str) -> str:
    """The station id an agent publishes with: ``agent-<vehicle>``."""
    return f"{AGENT_STATION_PREFIX}{vehicle_id}"


def mission_digest(mission: Any) -> str:
    """SHA-256 (16 hex characters) of the mission without what differs between the ground
    station's copy and a vehicle's (link URLs, system ids, key file paths): the same mission
    file, the same digest."""
    from planning.mission import mission_to_dict

    data = mission_to_dict(mission)
    for v in data.get("vehicles", []):
        for name in ("url", "sysid", "signing_key"):
            v.pop(name, None)
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class SkewMeter:
    """The agent's clock skew against its ground station: receive wall time minus the
    heartbeat's ``sent_wall``, i.e. clock offset + one-way latency. The minimum over the last
    ``window`` heartbeats bounds the offset from above (the latency is ≥ 0); the median says
    how much the bus adds."""

    def __init__(self, window: int = 64) -> None:
        self._samples: deque[float] = deque(maxlen=window)
        self._lock = threading.Lock()

    def add(self, received_wall: float, sent_wall: float) -> None:
        with self._lock:
            self._samples.append(received_wall - sent_wall)

    def summary(self) -> dict[str, float] | None:
        with self._lock:
            xs = list(self._samples)
        if not xs:
            return None
        return {"min_s": min(xs), "median_s": statistics.median(xs), "max_s": max(xs),
                "samples": float(len(xs))}
