"""Preflight: everything that stops a takeoff, in words — six checks per vehicle (link,
signing, estimator, position in its home box, battery, not armed), the log's own problems, the
autopilots' limits against the plan (the plan gate), the geofence and the GCS-loss failsafe."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from executor.flight.events import vehicle_problem
from executor.flight.gates import home_gap
from executor.flight.waits import parallel
from vehicles.driver import VehicleDriver
from vehicles.state import VehicleState

if TYPE_CHECKING:
    from executor.flight.flight import Flight

Check = Callable[[Any, VehicleDriver, VehicleState, float], list[str]]


class Preflight:
    """The preflight phase of one flight; ``gate_refused`` when the plan gate said no."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.gate_refused = False

    # preflight checks: (vehicle, driver, state, now) -> problems; the list is open
    def checks(self) -> list[Check]:
        return [self.check_link, self.check_signing, self.check_estimator,
                self.check_position, self.check_battery, self.check_armed]

    def check_link(self, v: Any, drv: VehicleDriver, s: VehicleState, now: float) -> list[str]:
        """Heard from recently (any message, within the loss timeout the vehicle's own
        heartbeat rate sets: PX4 grants no faster than 1 Hz) and not losing too much."""
        link = s.link
        o = self.f.options
        out = []
        if link.vehicle_lost or link.message_age > link.loss_timeout:
            out.append(f"{v.id}: nothing received for {link.message_age:.1f} s (loss timeout "
                       f"{link.loss_timeout:.1f} s)")
        if link.loss > o.max_loss:
            out.append(f"{v.id}: link loses {100 * link.loss:.0f} % of packets "
                       f"(limit {100 * o.max_loss:.0f} %)")
        return out

    def check_signing(self, v: Any, drv: VehicleDriver, s: VehicleState,
                      now: float) -> list[str]:
        """A vehicle meant to be signed must answer signed, with its key."""
        problem = drv.signing_problem()
        if problem:
            return [problem]
        if drv.link.signing is not None and not drv.signed:
            return [f"{v.id}: meant to be signed ({drv.link.signing.describe()}) but no "
                    "message from it verified"]
        return []

    def check_estimator(self, v: Any, drv: VehicleDriver, s: VehicleState,
                        now: float) -> list[str]:
        """Refuse a bad estimate, naming the flags (PX4 ESTIMATOR_STATUS, ArduPilot
        EKF_STATUS_REPORT), and a vehicle whose autopilot says it cannot arm (SYS_STATUS
        pre-arm check): :meth:`vehicles.autopilots.base.Autopilot.preflight_problems`."""
        return drv.autopilot.preflight_problems(v.id, s)

    def check_position(self, v: Any, drv: VehicleDriver, s: VehicleState,
                       now: float) -> list[str]:
        """A valid position, in its home box up to the mission's ``home_tolerance`` (the
        estimate drifts on the ground)."""
        if not s.position_valid(now, stale_after=1.0):
            why = "no local origin" if s.origin is None else (
                "estimator reports no absolute position" if s.estimator_ok is False
                else "no recent LOCAL_POSITION_NED")
            return [f"{v.id}: position estimate not valid ({why})"]
        gap = home_gap(v.home.lo, v.home.hi, s.position, footprint=s.on_ground)
        tol = float(getattr(v, "home_tolerance", 0.5))
        where = "horizontal footprint" if s.on_ground else "position"
        text = (f"{v.id}: {gap:.2f} m outside its home box ({where} "
                f"[{s.position[0]:.2f}, {s.position[1]:.2f}, {s.position[2]:.2f}], "
                f"box {list(v.home.min)}..{list(v.home.max)}")
        if gap > tol:
            return [text + f"; home_tolerance {tol:g} m)"]
        if gap > 0:
            self.f._event("preflight", text + f", within home_tolerance {tol:g} m)",
                          vehicle=v.id, home_gap=gap)
        return []

    def check_battery(self, v: Any, drv: VehicleDriver, s: VehicleState,
                      now: float) -> list[str]:
        if s.battery_remaining is None:
            return [f"{v.id}: battery level unknown"]
        if s.battery_remaining < self.f.options.min_battery:
            return [f"{v.id}: battery {100 * s.battery_remaining:.0f} % below "
                    f"{100 * self.f.options.min_battery:.0f} %"]
        return []

    def check_armed(self, v: Any, drv: VehicleDriver, s: VehicleState,
                    now: float) -> list[str]:
        return [f"{v.id}: already armed on the ground"] if s.armed and s.on_ground else []

    def read_autopilot_limits(self) -> tuple[dict[str, Any], list[str]]:
        """Each vehicle's own limits (:class:`executor.flight.plan_gate.AutopilotLimits`), read
        with ``PARAM_REQUEST_READ`` (:meth:`vehicles.driver.VehicleDriver.read_limits`), and the
        vehicles whose limits could not be read (one line each: refused)."""
        from executor.flight.plan_gate import autopilot_limits

        f = self.f
        timeout = f.options.param_timeout
        retries = f.options.param_retries

        def one(vid: str) -> Any:
            return autopilot_limits(f.drivers[vid].read_limits(timeout=timeout,
                                                               retries=retries))

        out: dict[str, Any] = {}
        problems: list[str] = []
        for vid, r in parallel(f, one, f.drivers).items():
            if isinstance(r, Exception):
                problems.append(vehicle_problem(vid, r, "cannot read its limits"))
            else:
                out[vid] = r
                f._event("limits", f"{vid}: autopilot limits {r.describe()}", vehicle=vid,
                         limits=r.as_dict())
        return out, problems

    def run(self) -> list[str]:
        """Everything that stops a takeoff, in words (empty: go)."""
        f = self.f
        f.phase = "preflight"
        problems: list[str] = []
        now = f.clock.now()
        for v in f.mission.vehicles:
            drv = f.drivers[v.id]
            s = drv.state()
            if s.link is None or not s.link.connected:
                problems.append(f"{v.id}: no heartbeat")
                continue
            if s.position is not None and s.on_ground:
                f.ground_z[v.id] = float(s.position[2])
            for check in self.checks():
                problems += check(v, drv, s, now)
        if f.log is not None and not problems:
            problems += f.log.preflight_problems(f.plan)
        if not problems:
            f.interrupts.check()
            f.vehicle_limits, problems = self.read_autopilot_limits()
        if not problems and f.vehicle_limits:
            from executor.flight.plan_gate import check_vehicle_limits

            refused = [str(p) for p in check_vehicle_limits(f.plan, f.vehicle_limits)]
            for p in refused:
                f._event("plan_gate", p, level="error")
            if refused:
                self.gate_refused = True
                return refused
        if not problems:
            f.interrupts.check()
            problems = f.safeguards.upload_fences()
        if not problems:
            f.interrupts.check()
            problems = f.safeguards.set_gcs_failsafes()
        for p in problems:
            f._event("preflight", p, level="error")
        if problems:
            return problems
        f._event("preflight", "preflight passed: " + ", ".join(
            f"{vid} {d.state().mode}" for vid, d in f.drivers.items()))
        return []
