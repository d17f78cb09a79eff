"""Arming, takeoff and the transit to the plan's first samples.

Nothing takes off unless every vehicle armed. The transit ends when every drone's position
*averaged over a window* is at its first sample and its heading at the first sample's yaw
(:class:`executor.flight.gates.ArrivalGate`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from executor.flight.events import FlightAborted
from executor.flight.gates import ArrivalGate
from executor.flight.streamer import hold_rows, line_rows, sample_rows
from executor.flight.waits import parallel, wait, wait_state
from vehicles.autopilots import CommandError, CommandResult
from vehicles.state import VehicleState

if TYPE_CHECKING:
    from executor.flight.flight import Flight

#: arming commands sent when the autopilot answers MAV_RESULT_TEMPORARILY_REJECTED (a transient
#: pre-arm condition), ARM_RETRY_PAUSE vehicle seconds apart: more than the second of continuous
#: stream PX4 wants before it counts the offboard signal as back
ARM_ATTEMPTS = 3
ARM_RETRY_PAUSE = 1.5
MAV_RESULT_TEMPORARILY_REJECTED = 1  # MAVLink common MAV_RESULT


class Takeoff:
    """Offboard entry, arming, takeoff and transit of one flight."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.arm_sent: set[str] = set()  # the executor sent these an arm command

    def take_control(self) -> None:
        """Offboard entry and arming for every vehicle; nothing takes off unless all armed."""
        f = self.f
        f.phase = "arming"
        streamer = f.streamer
        assert streamer is not None
        start = streamer.next_tick() + 1
        for vid, drv in f.drivers.items():
            s = drv.state()
            if drv.autopilot.takeoff_by_setpoints or not s.on_ground:
                streamer.set_segment(vid, f.segment(vid, start, hold_rows(s), "hold"))

        def enter(vid: str) -> CommandResult | None:
            drv = f.drivers[vid]
            self._hold_first(vid)
            f.expect(vid, "offboard", "offboard entry")
            try:
                return drv.enter_offboard(lambda: streamer.stream_age(vid))
            except CommandError as exc:
                if exc.result.result is not None:
                    raise  # refused, with the autopilot's reason
                # no ack at all (a lossy link): the heartbeat says whether it switched; if
                # not, one more try
                if wait_state(f, vid, lambda s: s.offboard, 1.0):
                    return None
                return drv.enter_offboard(lambda: streamer.stream_age(vid))

        problems = [f"{r}" for r in parallel(f, enter, f.drivers).values()
                    if isinstance(r, Exception)]
        if problems:
            raise FlightAborted("; ".join(problems))
        f.interrupts.check()

        def arm(vid: str) -> CommandResult | None:
            drv = f.drivers[vid]
            if drv.state().armed:
                return None
            self.arm_sent.add(vid)
            for attempt in range(ARM_ATTEMPTS):
                try:
                    res: CommandResult | None = drv.arm()
                    break
                except CommandError as exc:
                    if exc.result.result == MAV_RESULT_TEMPORARILY_REJECTED \
                            and attempt + 1 < ARM_ATTEMPTS:
                        # PX4 refuses arming "temporarily" while a pre-arm condition is
                        # transient — "Offboard signal lost" after a gap in our stream (a
                        # loaded ground station): the stream runs on, so try again once it
                        # has been heard for a while
                        f._event("arm_retry", f"{vid}: {exc}: trying again", level="warning",
                                 vehicle=vid)
                        f.clock.sleep(ARM_RETRY_PAUSE)  # vehicle s: in lockstep, heard
                        continue
                    if exc.result.result is not None:
                        raise  # refused, with the autopilot's reason
                    # no ack at all (a lossy link): its heartbeat says whether it armed; if
                    # not, one more try
                    res = None if wait_state(f, vid, lambda s: s.armed, 1.0) else drv.arm()
                    break
            f.controlled.add(vid)
            return res

        results = parallel(f, arm, f.drivers)
        refused = {vid: r for vid, r in results.items() if isinstance(r, Exception)}
        for vid, r in results.items():
            if not isinstance(r, Exception):
                f.controlled.add(vid)
        if refused:
            for vid, exc in refused.items():
                f._event("arm_refused", str(exc), level="error", vehicle=vid)
            raise FlightAborted("nothing took off: " + "; ".join(str(e)
                                                               for e in refused.values()))
        f._event("armed", "all vehicles armed")

    def _hold_first(self, vid: str) -> None:
        """A PX4 that auto-disarmed after an offboard flight reports OFFBOARD again while it
        stands disarmed (its user-intended mode): switch it to its hold mode first, so that
        OFFBOARD is entered — and confirmed by its heartbeat — as a commanded transition with
        our setpoint stream running, never found already set from the last flight."""
        f = self.f
        drv = f.drivers[vid]
        ap = drv.autopilot
        s = drv.state()
        if ap.stream_before_offboard <= 0 or not s.offboard or s.armed:
            return
        f._event("hold_first", f"{vid}: reports {s.mode} while disarmed (left from its last "
                 f"flight): {ap.hold_mode} first", vehicle=vid)
        try:
            drv.hold()
        except CommandError as exc:
            if exc.result.result is not None:
                raise
        interval = s.link.heartbeat_interval if s.link is not None else None
        pause = 2.5 * (interval or 1.0) + 0.5
        if not wait_state(f, vid, lambda st: not st.offboard, pause):
            raise FlightAborted(f"{vid}: still {drv.state().mode} {pause:.1f} s after "
                                f"commanding {ap.hold_mode}")

    def takeoff_and_transit(self) -> None:
        """Take every drone (taking off if landed) to its plan's first sample; wait until each
        one's mean position and heading over ``arrive_window`` are there."""
        f = self.f
        f.phase = "takeoff"
        assert f.streamer is not None
        targets = {vid: sample_rows(f.plan.trajectories[vid], np.array([0.0]))[0]
                   for vid in f.drivers}
        # ArduPilot: NAV_TAKEOFF first (a landed Copter ignores position targets)
        climbers = [vid for vid, d in f.drivers.items()
                    if not d.autopilot.takeoff_by_setpoints and d.state().on_ground]

        def takeoff(vid: str) -> None:
            drv = f.drivers[vid]
            s = drv.state()
            ground = s.position[2]
            alt = max(0.5, float(targets[vid][2] - ground))
            drv.takeoff(alt)
            wait(f, lambda: drv.state().position[2] >= ground + 0.9 * alt
                 or vid in f.lost, 30.0 + 3 * alt, f"{vid} to climb to {alt:.1f} m")

        if climbers:
            f._event("takeoff", "takeoff: " + ", ".join(climbers))
            for r in parallel(f, takeoff, climbers).values():
                if isinstance(r, Exception):
                    raise FlightAborted(str(r))
        f.interrupts.check()
        f.phase = "transit"
        start = f.streamer.next_tick() + 2
        longest = 0.0
        for vid, drv in f.drivers.items():
            if vid in f.lost:
                continue
            s = drv.state()
            rows = self.transit_rows(vid, s, targets[vid])
            longest = max(longest, len(rows) * f.ts)
            f.streamer.set_segment(vid, f.segment(vid, start, rows, "transit"))
        f._event("transit", f"going to the first samples ({longest:.1f} s)")
        self._arrive(targets, longest)
        if not f.controlled:
            raise FlightAborted("no vehicle left under control")

    def _arrive(self, targets: dict[str, np.ndarray], longest: float) -> None:
        """Wait for the arrival gate (every vehicle still under control at its first sample),
        at least the transit's duration ``longest`` and at most that plus ``arrive_timeout``."""
        f = self.f
        o = f.options
        gate = ArrivalGate({vid: (targets[vid][0:3], float(targets[vid][9]))
                            for vid in f.drivers},
                           window=o.arrive_window, tolerance=o.arrive_tolerance,
                           yaw_tolerance=o.arrive_yaw_tolerance, max_speed=o.arrive_max_speed,
                           long_window=o.arrive_long_window,
                           max_yaw_rate=o.arrive_max_yaw_rate)
        started = f.clock.now()
        deadline = started + longest + o.arrive_timeout
        while True:
            if f.clock.now() > started + longest + o.arrive_long_window:
                gate.lengthen()  # a windy hover: its mean over a few seconds
            f.interrupts.check()
            active = [v for v in f.drivers if v not in f.lost]
            if not active:
                raise FlightAborted("no vehicle left under control")
            for vid in active:
                s = f.drivers[vid].state()
                gate.add(vid, s.position_time, s.position, s.attitude.yaw)
            # never before the transit's own rows are flown: their tail (the end of the turn)
            # may already be inside the gate's tolerances
            if f.clock.now() >= started + longest and gate.all_arrived(active):
                break
            if f.clock.now() > deadline:
                late = [gate.describe(v) for v in active if not gate.arrived(v)]
                raise FlightAborted(f"transit: not at the first sample after "
                                    f"{longest + o.arrive_timeout:.0f} s: " + "; ".join(late))
            f.clock.poll()
        f._event("arrived", "at the first samples: " + ", ".join(
            f"{v} {gate.miss(v)[0]:.2f} m {math.degrees(gate.miss(v)[1]):.0f}°"
            for v in f.drivers if v not in f.lost))

    def transit_rows(self, vid: str, s: VehicleState, target: np.ndarray) -> np.ndarray:
        """From where ``vid`` is to ``target``: climb (or descend) first when the height
        differs by more than 0.3 m, then straight across, at ``transit_speed`` of its
        limits.

        The climb keeps the current heading and the turn to the first sample's yaw comes after
        it, in the air: a multicopter on the ground does not yaw (PX4 holds the heading until
        the land detector says airborne; its takeoff ramp MPC_TKO_RAMP_T holds it there for
        the first seconds of the climb), so a turn planned during the climb is flown late,
        all at once, overshooting, and the arrival gate's heading check then passes by luck
        a second earlier or later."""
        f = self.f
        lim = f.mission.vehicle(vid).limits
        frac = f.options.transit_speed
        v_h = frac * float(min(lim.velocity.hi[:2].min(), -lim.velocity.lo[:2].max()))
        a_h = frac * float(min(lim.acceleration.hi[:2].min(), -lim.acceleration.lo[:2].max()))
        v_z = frac * float(min(lim.velocity.hi[2], -lim.velocity.lo[2]))
        a_z = frac * float(min(lim.acceleration.hi[2], -lim.acceleration.lo[2]))
        p = np.asarray(s.position, float)
        yaw = s.attitude.yaw
        goal, goal_yaw = target[0:3], float(target[9])
        if s.on_ground or abs(goal[2] - p[2]) > 0.3:
            up = np.array([p[0], p[1], goal[2]])
            climb = line_rows(p, up, yaw, yaw, v_z, a_z, f.ts)
            move = line_rows(up, goal, yaw, goal_yaw, v_h, a_h, f.ts)
            return np.vstack([climb, move[1:]])
        return line_rows(p, goal, yaw, goal_yaw, min(v_h, v_z), min(a_h, a_z), f.ts)
