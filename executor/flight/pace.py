"""The mission clock paced by the vehicles' own clocks.

A simulated autopilot does not always run at wall speed: PX4's SIH SITL steps its physics in
lockstep with its own clock and sleeps a fixed interval between steps, so on a shared machine
it runs at 0.83–0.99 x wall time (measured from ATTITUDE ``time_boot_ms`` against arrival).
A ground station that streams the plan by wall time then asks the vehicle for the plan sped
up by 1/r in the vehicle's own physics: velocities 1/r and accelerations 1/r² above the
planned ones, the plan's dynamic limits broken, the tracking error and the heading error
growing through the mission. The plan's time is the vehicles' time, so the station follows
it: with every vehicle's boot clock τ_i (seconds, from ATTITUDE) and the station's schedule
position S (:class:`executor.flight.clock.Clock`, wall seconds), anchored at the first report
of each vehicle (S_a, τ_a),

    S <= min_i [ S_a,i + (τ_i − τ_a,i + L) / K + min(m − w_i, E) ],

w_i the wall time τ_i arrived, m now, L the lead (vehicle seconds), E the extrapolation
(wall seconds): the mission clock never runs ahead of the slowest vehicle's own clock by
more than L. A vehicle at wall speed (real hardware) never holds the clock except for link
latency above L; one silent for :data:`STALE_S` wall seconds (a lost link, a stopped process)
holds nobody, and is anchored afresh when it is heard again, as is one whose clock went
back (a reboot). Time the clock is held becomes its slip (``lockstep_held`` in the log).
"""

from __future__ import annotations

import math
import threading
import time

__all__ = ["EXTRAPOLATE_S", "LEAD_S", "STALE_S", "VehicleClockPace"]

#: vehicle seconds the station's clock may run ahead of the slowest vehicle's own clock
LEAD_S = 0.1
#: wall seconds a vehicle's last report is carried forward at wall speed
EXTRAPOLATE_S = 0.2
#: wall seconds without a report after which a vehicle no longer holds the clock
STALE_S = 0.5


class VehicleClockPace:
    """A clock's pace (:class:`executor.flight.clock.LockstepMember`): its bound is the
    vehicles' own clocks. Fed by :meth:`sample` (receiver threads, per ATTITUDE), read by the
    clock under the clock's lock."""

    def __init__(self, speedup: float = 1.0, lead: float = LEAD_S) -> None:
        self.speedup = float(speedup)
        self.lead = float(lead)
        # the station's schedule position last published, and when (time.monotonic())
        self._pos: tuple[float, float] | None = None
        # vehicle -> (S_a, τ_a, w_last, τ_last); replaced whole (one reference, no lock)
        self._vehicles: dict[str, tuple[float, float, float, float]] = {}
        self._mx = threading.Lock()
        self.anchors = 0  # anchorings so far (first reports, reboots, returns)

    def sample(self, vid: str, boot_s: float, wall: float | None = None) -> None:
        """One report of ``vid``'s boot clock ``boot_s`` (s), arrived at ``wall``
        (``time.monotonic()``; now if None)."""
        w = time.monotonic() if wall is None else wall
        with self._mx:
            old = self._vehicles.get(vid)
            if old is not None and boot_s >= old[3] and w - old[2] <= STALE_S:
                if boot_s > old[3]:
                    self._vehicles[vid] = (old[0], old[1], w, boot_s)
                return
            # first heard, heard again after a silence, or its clock went back: anchor it at
            # the station's present position (it holds the clock only from here on)
            pub = self._pos
            s = w if pub is None else pub[0] + min(max(w - pub[1], 0.0), EXTRAPOLATE_S)
            self._vehicles[vid] = (s, boot_s, w, boot_s)
            self.anchors += 1

    def forget(self, vid: str) -> None:
        """``vid`` no longer holds the clock (lost, landed for good)."""
        with self._mx:
            self._vehicles.pop(vid, None)

    # ---- LockstepMember ------------------------------------------------------------------------
    def publish(self, position: float, at: float | None = None) -> None:
        """The station's schedule position, reached at ``at`` (``time.monotonic()``; now if
        None)."""
        self._pos = (position, time.monotonic() if at is None else at)

    def bound(self, now: float | None = None) -> float:
        m = time.monotonic() if now is None else now
        k = self.speedup
        best = math.inf
        for s_a, tau_a, w, tau in list(self._vehicles.values()):
            age = m - w
            if age > STALE_S:
                continue
            b = s_a + (tau - tau_a + self.lead) / k + min(max(age, 0.0), EXTRAPOLATE_S)
            if b < best:
                best = b
        return best

    def close(self) -> None:
        with self._mx:
            self._vehicles.clear()
