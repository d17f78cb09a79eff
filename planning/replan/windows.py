"""Rejoin candidates of a single-drone replan (paper §4.3: t̂ and the tasks in the window)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from planning.mission import Limits
from planning.replan.corrections import (
    rejoin_reachable,
)
from planning.replan.requests import (
    DroneState,
    ReplanRequest,
    reference_state,
)
from planning.replan.units import (
    service_window,
)
from planning.stl.signals import steps as to_steps

log = logging.getLogger(__name__)


@dataclass
class _Window:
    k_end: int
    units: tuple[str, ...]  # units to serve inside the window
    note: str




class _Windows:
    """Rejoin candidates (a part of :class:`Replanner`)."""

    # ---- single drone ------------------------------------------------------------------------
    def _others(self, req: ReplanRequest) -> dict[str, np.ndarray]:
        names = req.others if req.others is not None else [
            v for v in req.references if v != req.vehicle_id]
        out = {v: np.asarray(req.references[v].p, float) for v in names if v != req.vehicle_id}
        for vid, pos in req.obstacles.items():
            if vid != req.vehicle_id and vid not in out:
                out[vid] = np.asarray(pos, float).reshape(1, 3)
        return out

    def _served(self, req: ReplanRequest) -> tuple[list[tuple[int, int, int, str]], int]:
        """The reference's service windows (s_u, e_u, n_u, u) of the drone's units not done,
        sorted, and the home-hold start (computed once per request)."""
        cached = req.__dict__.get("_served")
        if cached is not None:
            return cached
        m = self.mission
        ts = m.ts
        ref = req.references[req.vehicle_id]
        served: list[tuple[int, int, int, str]] = []
        for uid in req.route:
            if uid in req.done or uid not in self.units:
                continue
            w = service_window(self.units[uid], ref.p, ts)
            if w is None:
                continue  # the reference does not serve it: not this replan's business
            served.append((w[0], w[1], to_steps(self.units[uid].duration, ts), uid))
        served.sort()
        home_k = min(m.timing.steps - self.n_home, len(ref.t) - 1)
        req.__dict__["_served"] = (served, home_k)
        return served, home_k

    def windows(self, req: ReplanRequest, state: DroneState | None = None,
                limits: Limits | None = None) -> list[_Window]:
        """Rejoin candidates k_e and W, the units the window itself must serve.

        The reference serves unit u in [s_u, e_u] (its longest run inside, >= n_u + 1 samples,
        n_u = round(T_u/Ts)). Rejoining at k_e leaves u to the reference iff
        e_u − max(k_e, s_u) >= n_u, i.e. k_e <= L_u = e_u − n_u. Every k_e in [k_min, L],
        L = min(min_u L_u, home-hold start), therefore rejoins with W = ∅: the first candidate is
        t̂ = the next task's start clamped into [k_min, L] (paper §4.3), the second L (more time
        to catch up). Past L the window must serve the units with L_u < k_e itself: the next
        candidates are the next task starts (or the home-hold start) after L.

        Given the (clipped) ``state`` and the ``limits``, a rejoin the dynamics cannot reach
        within the limits (:func:`rejoin_reachable`, exact per axis) is not tried: the first
        candidate moves to the earliest reachable rejoin up to L, and the later ones are
        skipped until one is reachable — IPOPT takes its whole budget to find an infeasible
        window infeasible (measured: 24–130 ms for a 1.2 m push 1.3 s before a task).
        """
        ts = self.mission.ts
        k_s = int(req.splice_step)
        k_min = k_s + max(1, to_steps(self.settings.min_window, ts))
        n_max = max(self.settings.buckets)
        served, home_k = self._served(req)
        limit = min([e - n for _s, e, n, _u in served] + [home_k])
        ref = req.references[req.vehicle_id]

        def inside(k_e: int) -> tuple[str, ...]:
            return tuple(u for s, e, n, u in served if e - max(k_e, s) < n)

        def reachable(k_e: int) -> bool:
            if state is None or limits is None:
                return True
            target = reference_state(ref, k_e)
            return rejoin_reachable(state, target.p, target.v, k_e - k_s, ts, limits)

        out: list[_Window] = []
        if limit >= k_min:
            starts = [s for s, _e, _n, _u in served if s >= k_min]
            first = min(max(min(starts + [limit]), k_min), limit, k_s + n_max)
            latest = min(limit, k_s + n_max)
            note = ("next task" if starts and first == starts[0]
                    else f"rejoin at t={first * ts:.2f} s")
            if not reachable(first):
                ahead = [k for k in sorted({int(round(x)) for x in np.linspace(
                    first, latest, max(2, self.settings.fallback_windows))}) if k > first]
                first = next((k for k in ahead if reachable(k)), -1)
                note = f"earliest reachable rejoin t={first * ts:.2f} s"
            if first >= 0:
                out.append(_Window(first, (), note))
                if latest != first:
                    out.append(_Window(latest, (), "latest rejoin without a task in the window"))
        later = sorted({s for s, _e, _n, _u in served if s > limit and s >= k_min}
                       | ({home_k} if home_k >= k_min else set()))
        for k_e in later:
            units = inside(k_e)
            if units and k_e - k_s <= n_max * 2 and reachable(k_e):
                out.append(_Window(k_e, units, f"serving {', '.join(units)} on the way"))
                if len([w for w in out if w.units]) >= 2:
                    break
        return out[: self.settings.max_anchors]

