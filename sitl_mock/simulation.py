"""The simulation step of a mock vehicle: faults, failsafes, modes, control, physics, the land
detector, battery and the geofence check, one physics step (dt = 1/250 s) at a time.
"""

from __future__ import annotations

import logging
import math

from sitl_mock.controller import Setpoint
from sitl_mock.estimator import EstimatedState
from sitl_mock.faults import FaultEvent
from sitl_mock.fence import FENCE, LocalFence, polygons_from_items
from sitl_mock.health import AT_REST_AFTER_S

log = logging.getLogger("sitl_mock.autopilot")

FENCE_CHECK_HZ = 10.0
_NO_ACCEL = (0.0, 0.0, 0.0)  # no external acceleration (no shove)


class SimulationMixin:
    """Advances simulated time (part of :class:`sitl_mock.core.Autopilot`)."""

    _estimate_restore_at: float | None = None  # when a fault's bad estimate ends

    # ================================================================== time / physics
    def step(self) -> None:
        """Advance one physics step: faults, failsafes, modes, control, physics, telemetry."""
        self.steps += 1
        t = self.steps * self.dt
        self.sim_time = t
        if self.faults.events:
            arm_t = None if self.ever_armed_at is None else t - self.ever_armed_at
            for ev in self.faults.pop_due(t, arm_t):
                self._apply_fault(ev)
        self.conditions.expire(t)
        if not self.ready and t >= self.cfg.ready_delay:
            self._become_ready()
        if self.mission.busy:
            self.mission.update(t)
        if self.armed:
            self.failsafes(t)
        if t >= self._next_fence_check:
            self._next_fence_check = t + 1.0 / FENCE_CHECK_HZ
            self._check_fence()
        self._control_and_physics(t)
        self._battery()
        if not self.crashed and t >= self._next_tel_due:
            self._telemetry(t)

    def _control_and_physics(self, t: float) -> None:
        s = self.quad.state
        dt = self.dt
        err = self.est_err
        # the estimator error grows only while the airframe flies: on the ground (touched down
        # before the land detector has said so, or spooling up for a takeoff) the EKF sees the
        # vehicle at rest, so a wandering estimate does not make the controller chase it over
        # the ground (flight2: AUTO.LAND at 0.14 m, the estimate flew 1.4 m to the fence)
        err.step(dt, not self.landed, at_rest=s.on_ground)
        est = self.est.update(s, err if err.active else None)
        sp = self.behaviour_setpoint(t) if self.armed else None
        self.active_sp = sp
        if self.armed and self.landed and sp is not None and self.wants_up(sp):
            self.landed = False
            self.flew_since_arming = True
            self._near_ground_time = 0.0
            err.on_takeoff()
            log.debug("liftoff at %.2f", t)
        if not self.armed:
            roll = pitch = yaw_rate = thrust = 0.0
            self.reset_control()
        elif self.landed or sp is None:
            roll = pitch = yaw_rate = 0.0
            thrust = 0.08  # spinning at idle
            self.reset_control()
        else:
            c = self.control(sp, est)
            roll, pitch, yaw_rate, thrust = c.roll, c.pitch, c.yaw_rate, c.thrust
        quad = self.quad
        quad.ext_accel = self._shove_accel(t) if self.shoves else _NO_ACCEL
        if self.wind.active:
            wn, we, wd = self.wind.update(t, dt)
        else:
            wn = we = wd = 0.0
        quad.step(roll, pitch, yaw_rate, thrust, wn, we, wd)
        landed = self.landed
        if not (landed and s.on_ground):
            self.moved_at = t
        # land detector: near the ground, slow, not trying to climb, for 0.5 s
        if not landed:
            slow = abs(s.vz) < 0.25 and s.vx * s.vx + s.vy * s.vy < 0.09
            if s.z > -0.05 and slow and (sp is None or not self.wants_up(sp)):
                self._near_ground_time += dt
                if self._near_ground_time >= 0.5:
                    self._on_landed(t)
            else:
                self._near_ground_time = 0.0

    def start_shove(self, accel: tuple[float, float, float], duration: float,
                    body: bool = False) -> None:
        """An external acceleration (m/s²; NED, or body frame x fwd y right z down) on the
        airframe for ``duration`` s from now."""
        self.shoves.append((self.sim_time + duration, accel, body))

    def _shove_accel(self, t: float) -> tuple[float, float, float]:
        if not self.shoves:
            return 0.0, 0.0, 0.0
        self.shoves = [sh for sh in self.shoves if sh[0] > t]
        if not self.shoves:
            self.on_shove_end()
        n = e = d = 0.0
        yaw = self.quad.state.yaw
        cy, sy = math.cos(yaw), math.sin(yaw)
        for _until, (a, b, c), body in self.shoves:
            if body:  # body frame, turned by the heading (level flight)
                a, b = cy * a - sy * b, sy * a + cy * b
            n, e, d = n + a, e + b, d + c
        return n, e, d

    def on_shove_end(self) -> None:
        return None

    def fence_breach_suppressed(self) -> bool:
        """Whether new breaches are ignored now (ArduPilot's manual recovery)."""
        return False

    def on_fence_clear(self) -> None:
        return None

    def at_rest(self) -> bool:
        """PX4's land detector ``at_rest``: landed and not moved for 1 s (from boot)."""
        return self.landed and self.sim_time - self.moved_at > AT_REST_AFTER_S

    def _on_landed(self, t: float) -> None:
        self.landed = True
        self.landed_since = t
        self.reset_control()
        self.est_err.on_landed()
        self.on_landed_hook()
        log.info("sys %d landed at %.2f", self.cfg.sysid, t)

    # ================================================================== setpoint helpers
    def estimate(self) -> EstimatedState:
        return self.est

    def hold_sp(self) -> Setpoint:
        x, y, z, yaw = self.hold_point
        return Setpoint(x=x, y=y, z=z, vx=0.0, vy=0.0, vz=0.0, yaw=yaw)

    def capture_hold(self) -> None:
        e = self.est
        self.hold_point = (e.x, e.y, e.z if not self.landed else self.ground_z(), e.yaw)

    def ground_z(self) -> float:
        """Where the estimate puts the ground (its z while landed)."""
        return self.est.z if self.landed else 0.0

    def _apply_fault(self, ev: FaultEvent) -> None:
        t = self.sim_time
        log.info("sys %d fault at %.2f: %s", self.cfg.sysid, t, ev.kind)
        s = self.quad.state
        if ev.kind == "wind":
            self.wind.set_steady(ev, t)
        elif ev.kind == "gust":
            self.wind.add_gust(ev, t)
        elif ev.kind == "push":
            s.x += ev.vector_ned[0]
            s.y += ev.vector_ned[1]
            s.z = min(0.0, s.z + ev.vector_ned[2])
            if s.z < 0.0:
                s.on_ground = False
        elif ev.kind == "shove":
            self.start_shove(ev.vector_ned, ev.duration)
        elif ev.kind in ("packet_loss", "latency", "link_cut"):
            self.conditions.apply(ev, t)
        elif ev.kind == "crash":
            self.crashed = True
            self.conditions.crashed = True
            self.armed = False
        elif ev.kind == "battery":
            self.battery = ev.percent / 100.0
        elif ev.kind == "estimator_fail":
            self.estimate_bad = True
            self._estimate_restore_at = t + ev.duration
        elif ev.kind == "home_shift":
            # PX4 commander HomePosition::update: home.alt -= offset, home.z += offset, and
            # the new home is published (sent at once)
            self.home_up += ev.magnitude
            self.send_named("HOME_POSITION")

    def _battery(self) -> None:
        current = self.current_a = self.quad.current_a(self.armed)
        mah = current * self.dt / 3.6
        self.consumed_mah += mah
        quad = self.cfg.quad
        assert quad is not None
        self.battery = max(0.0, self.battery - mah / quad.battery_mah)
        restore = self._estimate_restore_at
        if restore is not None and self.sim_time >= restore:
            self.estimate_bad = self.cfg.bad_estimate
            self._estimate_restore_at = None

    # ================================================================== geofence
    def _on_mission_change(self, mission_type: int) -> None:
        if mission_type != FENCE:
            return
        shapes = polygons_from_items(self.mission.lists[FENCE])
        self.fence = LocalFence.from_shapes(shapes, self.proj.project)
        log.info("sys %d fence: %d polygon(s), %d circle(s)", self.cfg.sysid,
                 len(self.fence.polygons), len(self.fence.circles))

    def fence_breached_at(self, n: float, e: float, z: float) -> set[str]:
        """Which fences the point (local NED of the estimate) breaks: 'polygon', 'alt',
        'distance'."""
        on, alt_max, hor_max = self.fence_limits()
        out: set[str] = set()
        if not on:
            return out
        if not self.fence.empty and self.fence.breached(n, e):
            out.add("polygon")
        if alt_max is not None and -z - self.home_up > alt_max:  # above the home, as now
            out.add("alt")
        if hor_max is not None and math.hypot(n, e) > hor_max:
            out.add("distance")
        return out

    def _check_fence(self) -> None:
        e = self.est
        now = self.fence_breached_at(e.x, e.y, e.z) if self.ready else set()
        new = now - self.fence_breaches
        cleared = bool(self.fence_breaches) and not now
        self.fence_breaches = now
        if cleared and self.armed:
            self.on_fence_clear()
        if new and self.armed and not self.landed and not self.fence_breach_suppressed():
            self.fence_breach_count += 1
            self.fence_breach_time = self.sim_time
            log.warning("sys %d fence breach: %s", self.cfg.sysid, ", ".join(sorted(new)))
            self.on_fence_breach(new)
