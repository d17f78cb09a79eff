"""What the vehicles are set up with for the flight, and put back after it: the workspace as
each vehicle's geofence, and a GCS-loss failsafe for a vehicle that has none (docs/safety.md).

Every parameter changed for the flight (the fence's enable, type, ceiling and breach action,
read before they are set; the GCS-loss failsafe's) is put back once the vehicle is disarmed —
on every exit path, for released and recovered vehicles too — and the log says, per vehicle,
what was restored (``gcs_failsafe`` / ``fence_restored`` events ``restored ...``) or why
not (still armed: the flight's settings stay, the safer state; no link).
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from executor.flight.events import vehicle_problem
from executor.flight.waits import parallel
from vehicles.fence import FenceError
from vehicles.link import LinkError
from vehicles.params import ParamError

if TYPE_CHECKING:
    from executor.flight.flight import Flight

log = logging.getLogger("executor.flight.flight")


def params_text(values: Mapping[str, float]) -> str:
    """``NAV_DLL_ACT 0, COM_OBL_RC_ACT 0``."""
    return ", ".join(f"{k} {float(v):g}" for k, v in values.items())


class Safeguards:
    """Fence upload, GCS-loss failsafes and their restoration."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.fence_reports: dict[str, Any] = {}
        self.gcs_failsafe: dict[str, dict[str, float]] = {}  # vid -> parameters to put back
        self.fence_previous: dict[str, dict[str, float]] = {}  # the same for the fence
        self._fence_before: dict[str, dict[str, float]] = {}  # all of them, as read before
        #: vehicle -> [ceiling top (m AMSL), the ceiling parameter as set (m above home)]
        self.ceilings: dict[str, list[float]] = {}
        self._ceiling_failed: set[str] = set()
        self._ceiling_said: set[str] = set()  # vehicles whose first move was shown
        self._lock = threading.Lock()  # the ceiling keeper and the restore, one at a time
        self._said_armed: set[str] = set()

    def upload_fences(self) -> list[str]:
        """K3: the workspace as each vehicle's geofence, uploaded, read back and compared,
        the breach action and ceiling set; the problems (one line each)."""
        f = self.f
        ws = f.mission.world.workspace
        origin = f.mission.world.origin
        o = f.options
        if not o.fence:
            f._event("fence", "--no-fence: no geofence uploaded: nothing on the vehicles "
                     "stops them at the workspace if the ground station fails or sends a "
                     "wrong setpoint", level="warning")
            return []

        def one(vid: str) -> Any:
            drv = f.drivers[vid]
            fence = drv.workspace_fence(origin, ws.lo, ws.hi)
            self._remember_fence(vid, fence.max_altitude, o.fence_action)
            for attempt in (1, 2, 3):  # a transfer or parameter set that failed is done again
                try:
                    return drv.upload_fence(fence, action=o.fence_action,
                                            timeout=max(1.5, o.param_timeout),
                                            retries=o.param_retries)
                except (FenceError, ParamError) as exc:
                    if attempt == 3:
                        raise
                    log.info("%s: fence upload failed (%s): again", vid, exc)
                    f.clock.sleep(1.0)  # the last transfer's late answers die out
            raise AssertionError("unreachable")

        problems = []
        for vid, r in parallel(f, one, f.drivers).items():
            if isinstance(r, Exception):
                problems.append(vehicle_problem(vid, r,
                                                "geofence not set; --no-fence flies without"))
            else:
                self.fence_reports[vid] = r
                if math.isfinite(r.top_amsl):
                    self.ceilings[vid] = [r.top_amsl, r.max_altitude]
                f._event("fence", f"{vid}: {r.describe()}", vehicle=vid,
                         vertices=r.vertices, max_altitude=r.max_altitude,
                         parameters=r.parameters, action=r.action)
        return problems

    def _remember_fence(self, vid: str, max_altitude: float, action: str) -> None:
        """The fence parameters' values before the flight sets them (those it changes)."""
        f = self.f
        drv = f.drivers[vid]
        try:
            wanted = drv.autopilot.fence_parameters(max_altitude, action)
            before = drv.read_params(list(wanted), timeout=f.options.param_timeout,
                                     retries=f.options.param_retries)
        except (ValueError, ParamError, LinkError) as exc:
            log.info("%s: fence parameters not read before the flight (%s)", vid, exc)
            return
        self._fence_before[vid] = {k: float(v) for k, v in before.items()}
        changed = {k: float(before[k]) for k, v in wanted.items()
                   if abs(float(before[k]) - float(v)) > 1e-6}
        if changed:
            self.fence_previous[vid] = changed

    def keep_ceilings(self) -> None:
        """While a vehicle is armed, its fence ceiling stays at the workspace top when its
        autopilot moves its home altitude in flight (PX4: ``HomePosition::update``;
        :meth:`vehicles.driver.VehicleDriver.keep_ceiling`); event ``fence_ceiling``. Called
        once a second (the link-statistics thread)."""
        f = self.f
        for vid, kept in list(self.ceilings.items()):
            drv = f.drivers[vid]
            s = drv.state()
            if not s.armed or drv.link.mav is None or s.link is None or \
                    s.link.vehicle_lost:
                continue
            with self._lock:
                if not drv.state().armed:
                    continue
                top, current = kept
                try:
                    done = drv.keep_ceiling(top, current, timeout=f.options.param_timeout)
                except (ParamError, LinkError) as exc:
                    if vid not in self._ceiling_failed:
                        self._ceiling_failed.add(vid)
                        f._event("fence_ceiling", f"{vid}: its home moved but the fence "
                                 f"ceiling could not be set again: {exc}", level="warning",
                                 vehicle=vid)
                    continue
                if done is None:
                    continue
                new, home_alt = done
                name = drv.autopilot.ceiling_parameter
                before = self._fence_before.get(vid, {})
                if name in before:  # put back after the flight, also when the preflight
                    # set left it as it was (then fence_previous did not have it)
                    self.fence_previous.setdefault(vid, {}).setdefault(name, before[name])
                kept[1] = new
                self._ceiling_failed.discard(vid)
            first = vid not in self._ceiling_said
            self._ceiling_said.add(vid)
            f._event("fence_ceiling", f"{vid}: its autopilot moved its home to "
                     f"{home_alt:.2f} m AMSL in flight: {name} {current:.2f} -> {new:.2f} m, "
                     f"the fence ceiling stays at the workspace top ({top:.2f} m AMSL)"
                     + (" (further moves: in the flight log)" if first else ""),
                     level="info" if first else "debug",  # PX4 SIH: ~20 moves a flight
                     vehicle=vid, parameter=name, previous=current, value=new,
                     home_alt=home_alt, top_amsl=top)

    def set_gcs_failsafes(self) -> list[str]:
        """The GCS-loss failsafe for the flight (docs/safety.md), with the vehicles' own API
        (:meth:`vehicles.driver.VehicleDriver.read_link_failsafe` / ``set_link_failsafe``):
        a vehicle that has one configured (PX4 ``NAV_DLL_ACT``, ArduPilot ``FS_GCS_ENABLE``
        non-zero) keeps it, and the flight says which; one that has none (their defaults) gets
        ``options.gcs_loss_action`` until it is disarmed again (the previous values are put
        back by :meth:`restore`). Problems (one line each) refuse the flight."""
        f = self.f
        action = f.options.gcs_loss_action
        if action is None:
            f._event("gcs_failsafe", "GCS-loss failsafe left as configured on the "
                     "vehicles (--gcs-loss-action none)", level="warning")
            return []
        timeout = f.options.param_timeout
        retries = f.options.param_retries

        def one(vid: str) -> str:
            drv = f.drivers[vid]
            current = drv.read_link_failsafe(timeout=timeout, retries=retries)
            if current.gcs_loss_enabled:
                return (f"{vid}: GCS-loss failsafe as configured on the vehicle: "
                        f"{current.describe()}")
            change = drv.set_link_failsafe(action, timeout=timeout, retries=retries)
            self.gcs_failsafe[vid] = dict(change.previous)
            return (f"{vid}: no GCS-loss failsafe was configured: set for this flight, "
                    f"restored once disarmed — {change.now.describe()}")

        problems = []
        for vid, r in parallel(f, one, f.drivers).items():
            if isinstance(r, Exception):
                problems.append(vehicle_problem(vid, r, "GCS-loss failsafe not set; "
                                                "--gcs-loss-action none flies without"))
            else:
                f._event("gcs_failsafe", r, vehicle=vid)
        return problems

    def pending(self) -> bool:
        return bool(self.gcs_failsafe or self.fence_previous)

    def restore(self) -> None:
        """Put back the parameters changed for the flight (vehicles that are disarmed; an
        armed one keeps the flight's settings, and the log says so once)."""
        with self._lock:
            self._restore()

    def _restore(self) -> None:
        f = self.f
        for kind, table in (("gcs_failsafe", self.gcs_failsafe),
                           ("fence_restored", self.fence_previous)):
            for vid, previous in list(table.items()):
                drv = f.drivers[vid]
                if drv.link.mav is None:
                    continue
                if drv.state().armed:
                    if vid not in self._said_armed:
                        self._said_armed.add(vid)
                        f._event(kind, f"{vid}: still armed: {params_text(previous)} not "
                                 "restored yet (the flight's settings stay)", level="warning",
                                 vehicle=vid)
                    continue
                try:
                    drv.restore_parameters(previous, timeout=f.options.param_timeout,
                                           retries=f.options.param_retries)
                except (ParamError, LinkError) as exc:
                    f._event(kind, f"{vid}: could not restore {params_text(previous)}: {exc}",
                             level="warning", vehicle=vid)
                    continue
                del table[vid]
                f._event(kind, f"{vid}: restored {params_text(previous)}", vehicle=vid,
                         restored=dict(previous))
