"""Ground station ↔ mock autopilot interop: real ``sitl_mock`` processes (MockFleet) driven by the
ground station's own classes (VehicleDriver, MavLink, GcsForwarder), on loopback.

Helpers only; the tests are the ``test_*.py`` files next to this one. Everything here waits on
conditions with generous time-outs (a loaded 2-core machine), never asserts on timing.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from ports import free_block  # noqa: E402

from sitl_mock.launcher import MockFleet, VehicleSpec, default_home  # noqa: E402
from vehicles.driver import VehicleDriver  # noqa: E402
from vehicles.frames import Geodetic  # noqa: E402
from vehicles.link import LinkHub  # noqa: E402
from vehicles.signing import SigningConfig  # noqa: E402

#: simulated time runs this much faster than wall time in these tests: short, yet light enough
#: for a loaded 2-core machine (MockFleet slips rather than jumps when it cannot keep up)
SPEEDUP = 3.0
WAIT = 30.0  # wall seconds any single condition may take before a test fails
#: the mock's PX4 port layout: vehicle i sends to ``base + i`` and binds ``base + PX4_BANK + i``
PX4_BANK = 40

class ScaledClock:
    """The link clock of a flight at ``speedup`` (as ``executor.flight.flight.Clock``): link-clock
    seconds are the mock's simulated seconds."""

    def __init__(self, speedup: float = SPEEDUP) -> None:
        self.speedup = float(speedup)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup


def wait_for(predicate: Callable[[], Any], what: str, timeout: float = WAIT,
             step: float = 0.02) -> Any:
    """Poll ``predicate`` until it returns something true (returned); AssertionError naming
    ``what`` after ``timeout`` wall seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(step)


def home_of(instance: int) -> tuple[float, float, float]:
    return default_home(instance)


def mission_origin() -> Geodetic:
    """The mission origin of these tests: vehicle 0's home."""
    return Geodetic(*home_of(0))


def specs(n: int = 1, autopilot: str = "px4", *, params: dict[str, float] | None = None,
          extra: Sequence[str] = (), **kw: Any) -> list[VehicleSpec]:
    return [VehicleSpec(i, i + 1, home_of(i), autopilot=autopilot, params=dict(params or {}),
                        extra_args=tuple(extra), **kw) for i in range(n)]


@contextlib.contextmanager
def fleet(vehicle_specs: Sequence[VehicleSpec], *, speedup: float = SPEEDUP,
          ready_delay: float | None = 1.0, base_port: int | None = None,
          **kw: Any) -> Iterator[MockFleet]:
    """Started mocks on free ports (or ``base_port``: a restart); always stopped."""
    f = MockFleet(list(vehicle_specs), speedup=speedup, ready_delay=ready_delay,
                  base_port=base_port or free_block(2, PX4_BANK), **kw)
    f.start()
    try:
        yield f
    finally:
        f.stop()


def connect(url: str, autopilot: str, *, vehicle_id: str = "uav1", clock: Any = None,
            signing: SigningConfig | None = None, hub: LinkHub | None = None,
            sysid: int | None = None, timeout: float = 20.0, origin: bool = True,
            **kw: Any) -> VehicleDriver:
    """A connected VehicleDriver whose local origin is known (unless ``origin`` is False;
    closed by the caller)."""
    drv = VehicleDriver(vehicle_id, url, autopilot, mission_origin(), sysid=sysid,
                        clock=clock or ScaledClock(), signing=signing, hub=hub, **kw)
    try:
        drv.connect(timeout * drv.clock.speedup)
        if origin:
            assert drv.wait_origin(timeout * drv.clock.speedup), f"{vehicle_id}: no origin"
    except BaseException:
        drv.close()
        raise
    return drv


class SetpointStream:
    """Streams one vehicle's setpoint at ``rate_hz`` of the link clock from a thread, as the
    executor's streamer does: ``row()`` returns the 10/11-column local-NED row to send."""

    def __init__(self, drv: VehicleDriver, row: Callable[[], Sequence[float]],
                 rate_hz: float = 20.0) -> None:
        self.drv = drv
        self.row = row
        self.period = 1.0 / rate_hz / drv.clock.speedup  # wall seconds
        self.started = math.nan
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="setpoints")

    def start(self) -> SetpointStream:
        self.started = self.drv.clock.now()
        self._thread.start()
        return self

    def age(self) -> float:
        return self.drv.clock.now() - self.started

    def _run(self) -> None:
        boot = time.monotonic()
        nxt = time.monotonic()
        while not self._stop.is_set():
            ms = int((time.monotonic() - boot) * 1000 * self.drv.clock.speedup)
            row = self.row()
            self.drv.send_bytes(row if isinstance(row, bytes) else
                                self.drv.encode_setpoint(ms, row))
            self.sent += 1
            nxt += self.period
            self._stop.wait(max(0.0, nxt - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def hold_row(n: float, e: float, d: float, yaw: float = 0.0) -> list[float]:
    """Position + yaw only (velocity and acceleration zero), yaw rate not sent."""
    return [n, e, d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw]


def velocity_setpoint(drv: VehicleDriver, vn: float, ve: float, vd: float,
                      yaw: float = 0.0) -> bytes:
    """A velocity-only SET_POSITION_TARGET_LOCAL_NED (position and acceleration ignored)."""
    from vehicles.link import mavlink

    m = mavlink
    mask = (m.POSITION_TARGET_TYPEMASK_X_IGNORE | m.POSITION_TARGET_TYPEMASK_Y_IGNORE
            | m.POSITION_TARGET_TYPEMASK_Z_IGNORE | m.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | m.POSITION_TARGET_TYPEMASK_AY_IGNORE | m.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    link = drv.link
    return link.pack(link.mav.set_position_target_local_ned_encode(
        0, link.target_system, link.target_component, mavlink.MAV_FRAME_LOCAL_NED, mask,
        0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, 0))


class Flying:
    """A vehicle taken off and held under offboard control (PX4 OFFBOARD, ArduPilot GUIDED)
    by a SetpointStream; ``target`` is the row it streams (replace it to move)."""

    def __init__(self, drv: VehicleDriver, altitude: float = 3.0) -> None:
        self.drv = drv
        self.altitude = altitude
        s = wait_for(lambda: (st := drv.state()).position_ned is not None and st,
                     "a local position")
        self.start_ned = np.array(s.position_ned, float)
        self.target = hold_row(float(s.position_ned[0]), float(s.position_ned[1]), -altitude)
        self.stream = SetpointStream(drv, lambda: self.target)

    def __enter__(self) -> Flying:
        drv = self.drv
        if drv.autopilot.takeoff_by_setpoints:  # PX4: stream, OFFBOARD, arm: it climbs
            self.stream.start()
            wait_for(lambda: drv.state().mode == "AUTO.LOITER" or drv.state().armed,
                     "PX4 ready")
            drv.enter_offboard(self.stream.age)
            drv.arm()
        else:  # ArduPilot: GUIDED, arm, NAV_TAKEOFF, then the stream
            drv.set_mode(drv.autopilot.offboard_mode)
            drv.arm()
            drv.takeoff(self.altitude)
            wait_for(lambda: self.height() > 0.8 * self.altitude, "ArduPilot takeoff")
            self.stream.start()
        wait_for(lambda: abs(self.height() - self.altitude) < 0.5, "reaching the altitude")
        return self

    def height(self) -> float:
        s = self.drv.state()
        return -float(s.position_ned[2]) if s.position_ned is not None else math.nan

    def __exit__(self, *exc: object) -> None:
        self.stream.stop()


def write_key(path: Path) -> SigningConfig:
    from vehicles.signing import write_key as _write

    _write(path)
    return SigningConfig.from_file(path)
