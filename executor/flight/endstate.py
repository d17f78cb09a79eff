"""Ask a vehicle, after a flight, how it really is: armed or not, on the ground or not.

The executor's own state of a vehicle is only what it last heard. After a flight (and in every
interrupt test) the autopilot is asked again on a fresh link: its HEARTBEAT (armed flag, mode)
and EXTENDED_SYS_STATE (``landed_state``), requested with ``MAV_CMD_REQUEST_MESSAGE``, and its
LOCAL_POSITION_NED (height above its local origin). ``executor dry-run`` does this for every
mock before stopping it; the tests do it for every phase of an interrupt.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from vehicles.driver import MSG, VehicleDriver
from vehicles.frames import Geodetic
from vehicles.link import mavlink
from vehicles.state import LandedState


@dataclass(frozen=True)
class EndState:
    """What a vehicle reported when asked (``reachable`` False: it did not answer)."""

    vehicle_id: str
    reachable: bool
    armed: bool | None = None
    mode: str | None = None
    landed: str | None = None  # MAV_LANDED_STATE name
    height: float | None = None  # m above its local origin (−z of LOCAL_POSITION_NED)

    @property
    def on_ground(self) -> bool:
        if self.landed == LandedState.ON_GROUND.name:
            return True
        return self.landed in (None, LandedState.UNDEFINED.name) and self.height is not None \
            and self.height < 0.3

    @property
    def safe(self) -> bool:
        """Disarmed on the ground."""
        return self.reachable and self.armed is False and self.on_ground

    def describe(self) -> str:
        if not self.reachable:
            return f"{self.vehicle_id}: did not answer"
        if self.height is None:
            h = "height ?"
        elif self.landed == LandedState.ON_GROUND.name:
            # on the ground the height is 0 above where it stands; what the estimate reads
            # (above its local origin) is the estimate's drift after touchdown
            h = f"height estimate {self.height:+.2f} m (drift on the ground)"
        else:
            h = f"height {self.height:.2f} m"
        return (f"{self.vehicle_id}: {'armed' if self.armed else 'disarmed'}, "
                f"{(self.landed or 'UNDEFINED').lower().replace('_', ' ')}, {self.mode}, {h}")


def probe(vehicle_id: str, url: str, autopilot: str, *, sysid: int | None = None,
          timeout: float = 5.0, signing_key: str | None = None) -> EndState:
    """Connect to ``url``, wait for heartbeat, landed state and position (≤ ``timeout`` wall
    seconds), disconnect. ``signing_key``: the vehicle's K1 key file (a signed vehicle
    ignores unsigned requests)."""
    signing = None
    if signing_key:
        from vehicles.signing import SigningConfig

        signing = SigningConfig.from_file(signing_key)
    drv = VehicleDriver(vehicle_id, url, autopilot, Geodetic(0.0, 0.0, 0.0), sysid=sysid,
                        signing=signing)
    try:
        drv.open()
        deadline = time.monotonic() + timeout
        if not drv.link.wait_heartbeat(timeout):
            return EndState(vehicle_id, False)
        next_ask = 0.0
        while time.monotonic() < deadline:
            s = drv.state()
            if s.landed != LandedState.UNDEFINED and s.position_ned is not None \
                    and math.isfinite(s.heartbeat_time):
                break
            if time.monotonic() >= next_ask:
                for name in ("EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"):
                    drv.commander.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, (MSG[name],),
                                               timeout=0.3, retries=1)
                next_ask = time.monotonic() + 1.0
            time.sleep(0.02)
        s = drv.state()
        height = None if s.position_ned is None else float(-s.position_ned[2])
        return EndState(vehicle_id, True, s.armed, s.mode, s.landed.name, height)
    finally:
        drv.close()


def probe_all(vehicles: Iterable[tuple[str, str, str, int | None]],
              timeout: float = 5.0,
              signing_keys: Mapping[str, str | None] | None = None) -> dict[str, EndState]:
    """:func:`probe` each (id, url, autopilot, sysid) at once (``signing_keys``: key file
    per vehicle id)."""
    items = list(vehicles)
    if not items:
        return {}
    keys = signing_keys or {}
    with ThreadPoolExecutor(max_workers=len(items)) as pool:
        futures = {vid: pool.submit(probe, vid, url, ap, sysid=sysid, timeout=timeout,
                                    signing_key=keys.get(vid))
                   for vid, url, ap, sysid in items}
        return {vid: f.result() for vid, f in futures.items()}


def unsafe(states: Mapping[str, EndState]) -> list[str]:
    """The vehicles not disarmed on the ground (or not answering)."""
    return sorted(vid for vid, s in states.items() if not s.safe)
