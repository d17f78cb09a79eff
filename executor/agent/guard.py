"""The agent's guard: separation from the neighbours' statuses and the ground-link policy.

Separation (:mod:`executor.agent.separation` for the prediction): on every streamer tick of
the mission, for each neighbour whose status is at most ``stale_after`` s old, the closest
predicted approach over ``horizon``; below Γ_dis (``mission.safety.separation``) the agent
holds (a braking splice), says so on the bus (``separation_hold``: neighbour, predicted
distance and when, the distance now) and resumes — a line back onto its plan,
``separation_resume`` — once every prediction has stayed at least Γ_dis + ``clear_margin``
for ``clear_for`` s, or at once when the ground station sends a splice.

Ground link: no ``ground_heartbeat`` for ``mission.safety.ground_link_timeout`` (vehicle s)
is a lost link (``ground_link_lost``); the mission's ``safety.on_ground_link_loss`` then acts:

* ``finish``: fly on (the mission clock starts on its own if the last heartbeat gave its
  start) and land in the home box at the end, as the flight always does;
* ``hold``: hold where it is; the flight's end (trajectory over, then its settle timeout)
  lands it there;
* ``land``: land now (the flight's second interrupt level: land at once, confirmed disarmed).

Before the mission start is known the silence may last ``pre_start_grace`` (10 s) — the
station may be busy building its solvers — and then every policy lands (nothing to fly to).
Heartbeats coming back (``ground_link_restored``) take the agent back: a ``hold`` rejoins
its plan, and the station's plans and splices are flown again.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from executor.agent import protocol as proto
from executor.agent.separation import (
    Neighbour,
    Threat,
    hold_trajectory,
    predict,
    rejoin_trajectory,
)
from executor.bus.messages import GroundHeartbeat, VehicleStatus
from planning.trajectory import VehicleTrajectory

if TYPE_CHECKING:
    from executor.agent.agent import Agent

log = logging.getLogger(__name__)


@dataclass
class GuardOptions:
    separation: bool = True
    horizon: float = 1.0  # s of mission time predicted ahead
    stale_after: float = 1.0  # s: older neighbour statuses are not extrapolated
    clear_for: float = 1.0  # s the conflict must stay clear before resuming
    clear_margin: float = 0.2  # m above Γ_dis to call it clear
    decel_fraction: float = 0.8  # of the vehicle's acceleration limit, braking to a hold
    rejoin_fraction: float = 0.6  # of its velocity/acceleration limits, back onto the plan
    pre_start_grace: float = 10.0  # s of silence tolerated before the mission start is known


class Guard:
    """Separation holds and the ground-link policy of one agent (module docstring)."""

    def __init__(self, agent: Agent, options: GuardOptions) -> None:
        self.a = agent
        self.o = options
        self.gamma = float(agent.mission.safety.separation)
        self.neighbours: dict[str, Neighbour] = {}
        self.hold_reason: str | None = None  # "separation" / "ground link" while holding
        self.flown: VehicleTrajectory | None = None  # the hold being flown, if any
        self.clear_since = math.nan
        self.link_lost = False
        self.policy = agent.mission.safety.on_ground_link_loss
        self.closest = math.inf  # the least predicted distance seen in the mission [m]
        self.latencies: list[float] = []
        self.land_asked = False
        self._lock = threading.Lock()
        lim = agent.vehicle.limits
        acc = float(min(lim.acceleration.hi.min(), -lim.acceleration.lo.max()))
        vel = float(min(lim.velocity.hi.min(), -lim.velocity.lo.max()))
        self.decel = options.decel_fraction * acc
        self.rejoin_v = options.rejoin_fraction * vel
        self.rejoin_a = options.rejoin_fraction * acc
        self._link_since = time.monotonic()

    # ---- inputs ------------------------------------------------------------------------------
    def on_neighbour(self, st: VehicleStatus) -> None:
        if st.t_mission is None:
            return
        p = np.asarray(st.position, float)
        v = np.asarray(st.velocity, float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return
        with self._lock:
            self.neighbours[st.vehicle] = Neighbour(st.vehicle, float(st.t_mission), p, v)
            if st.wall_time is not None and len(self.latencies) < 100_000:
                # sent (stamped by the neighbour's bus) to here
                self.latencies.append(time.time() - st.wall_time)

    def take_latencies(self) -> list[float]:
        """The neighbours' status latencies [wall s] since the last call."""
        with self._lock:
            out, self.latencies = self.latencies, []
        return out

    def on_heartbeat(self, hb: GroundHeartbeat) -> None:
        f = self.a.flight
        if hb.land and not self.land_asked and f is not None:
            self.land_asked = True
            self.a.event("ground_land", f"{self.a.vid}: the ground station asks to land now",
                         level="warning")
            f.interrupt(1)  # hold, then land; confirmed disarmed on the ground
        if self.link_lost:
            self.link_lost = False
            self.a.event(proto.LINK_RESTORED, f"{self.a.vid}: ground station back "
                         f"(boot {hb.boot}): following its plans again")
            # a ``hold`` for the link is resumed by the watch thread (:meth:`run`)

    def on_splice(self) -> None:
        """The ground station's splice replaces any hold."""
        with self._lock:
            was = self.hold_reason
            self.hold_reason = None
            self.flown = None
            self.clear_since = math.nan
        if was is not None:
            self.a.event(proto.RESUME, f"{self.a.vid}: resuming on the ground station's "
                         f"splice (held for {was})", reason="splice", held_for=was)

    # ---- separation --------------------------------------------------------------------------
    def threats(self, own_p: np.ndarray, t: float) -> list[Threat]:
        ref = self.flown or self.a.reference
        if ref is None:
            return []
        with self._lock:
            nbs = [n for n in self.neighbours.values() if t - n.t <= self.o.stale_after]
        return [predict(own_p, ref, t, n, self.o.horizon, self.a.ts) for n in nbs]

    def on_tick(self, tick: Any) -> None:
        """Flight hook thread, every tick: hold on a predicted conflict, resume once clear."""
        f = self.a.flight
        if not self.o.separation or f is None or tick.k is None or f.aborting:
            return
        vid = self.a.vid
        st = tick.states.get(vid)
        if st is None or st.position is None or vid not in tick.active:
            return
        t = float(tick.t)
        threats = self.threats(np.asarray(st.position, float), t)
        if not threats:
            worst = None
        else:
            worst = min(threats, key=lambda th: th.distance)
            self.closest = min(self.closest, worst.distance)
        if worst is not None and worst.distance < self.gamma:
            self.clear_since = math.nan
            if self.hold_reason is None:
                self._hold("separation", tick.k, worst)
            return
        if self.hold_reason != "separation":
            return
        clear = worst is None or worst.distance >= self.gamma + self.o.clear_margin
        if not clear:
            self.clear_since = math.nan
        elif not math.isfinite(self.clear_since):
            self.clear_since = t
        elif t - self.clear_since >= self.o.clear_for:
            self._resume("the conflict cleared", k=tick.k)

    def _hold(self, reason: str, k: int | None, threat: Threat | None = None) -> None:
        a = self.a
        f = a.flight
        if f is None or a.reference is None:
            return
        if k is None:
            s = f.streamer
            if s is None or s.mission_start is None:
                return
            k = s.next_tick() - s.mission_start + 2  # off the tick thread: a margin
        t_s = (k + 2) * a.ts
        traj = hold_trajectory(a.vid, self.flown or a.reference, t_s, self.decel, a.ts)
        try:
            f.splice(a.vid, traj, t_s)
        except ValueError as exc:
            log.info("agent %s: cannot hold: %s", a.vid, exc)
            return
        self.flown = traj
        self.hold_reason = reason
        if threat is not None:
            a.event(proto.HOLD, f"{a.vid}: holding: {threat.vehicle} predicted "
                    f"{threat.distance:.2f} m away in {threat.after:.2f} s (Γ_dis "
                    f"{self.gamma:g} m, {threat.now:.2f} m now)", level="warning",
                    neighbour=threat.vehicle, predicted=threat.distance, after=threat.after,
                    distance=threat.now, separation=self.gamma, at=t_s)
        else:
            a.event(proto.HOLD, f"{a.vid}: holding ({reason})", level="warning", reason=reason,
                    at=t_s)

    def _resume(self, why: str, k: int | None = None) -> None:
        a = self.a
        f = a.flight
        hold = self.flown
        if f is None or a.reference is None or hold is None:
            self.hold_reason = None
            return
        s = f.streamer
        if s is None or s.mission_start is None:
            return
        if k is None:
            k = s.next_tick() - s.mission_start + 2  # off the tick thread: a margin
        t_s = (k + 2) * a.ts
        end = hold.p[-1]
        traj = rejoin_trajectory(a.vid, end, float(hold.yaw[-1]), a.reference, t_s,
                                 self.rejoin_v, self.rejoin_a, a.ts)
        try:
            f.splice(a.vid, traj, t_s)
        except ValueError as exc:
            log.info("agent %s: cannot resume: %s", a.vid, exc)
            return
        was = self.hold_reason
        self.hold_reason = None
        self.flown = None
        self.clear_since = math.nan
        a.event(proto.RESUME, f"{a.vid}: resuming ({why}): back on its plan at "
                f"t={traj.t[0] + _line_time(traj, a.reference):.2f} s", reason=why,
                held_for=was, at=t_s)

    # ---- the ground link ---------------------------------------------------------------------
    def run(self) -> None:
        """Thread: watch the ground station's heartbeats; act on a loss (module docstring)."""
        a = self.a
        timeout = float(a.mission.safety.ground_link_timeout)
        self._link_since = time.monotonic()  # the flight starts now: a silence counts from here
        while not a.stopping:
            time.sleep(0.02)
            last = a.heartbeat_wall if math.isfinite(a.heartbeat_wall) else self._link_since
            silent = (time.monotonic() - last) * a.options.speedup
            hb = a.heartbeat
            waiting = not a._mission_started() and (hb is None or hb.mission_start_wall is None)
            # waiting at its first sample for a start nobody announced yet: a station that
            # is slow (building its solvers) is given pre_start_grace before the agent lands
            limit = max(timeout, self.o.pre_start_grace) if waiting else timeout
            if not self.link_lost and silent > limit:
                self.link_lost = True
                self._link_lost(silent)
            self._keep_link_hold()

    def _keep_link_hold(self) -> None:
        """``hold``: held while the link is lost, resumed once it is back (retried until the
        splice is taken: one refused as too late is tried again on the next round)."""
        a = self.a
        f = a.flight
        if f is None or f.aborting or not a._mission_started() or self.policy != "hold":
            return
        t = a.mission_time()
        if not math.isfinite(t) or t >= a.mission.horizon:
            return
        if self.link_lost and self.hold_reason is None:
            self._hold("ground link", None)
        elif not self.link_lost and self.hold_reason == "ground link":
            self._resume("the ground station is back")

    def _link_lost(self, silent: float) -> None:
        a = self.a
        f = a.flight
        hb = a.heartbeat
        started = a._mission_started()
        start_known = hb is not None and hb.mission_start_wall is not None
        policy = self.policy if (started or start_known) else "land"
        a.event(proto.LINK_LOST, f"{a.vid}: no heartbeat from the ground station for "
                f"{silent:.1f} s: {policy}" + ("" if policy == self.policy else
                                               " (the mission start is not known)"),
                level="warning", policy=policy, silent=silent)
        if f is None:
            return
        if policy == "land":
            f.interrupt(2)
        elif policy == "hold" and not started:
            f.interrupt(1)  # (once started, :meth:`_keep_link_hold` holds)


def _line_time(traj: VehicleTrajectory, plan: VehicleTrajectory) -> float:
    """How long the rejoin's line lasts (its samples before the plan's own)."""
    on_plan = np.isin(np.round(traj.t, 9), np.round(plan.t, 9))
    idx = np.flatnonzero(on_plan)
    return float(traj.t[idx[0]] - traj.t[0]) if len(idx) else float(traj.t[-1] - traj.t[0])
