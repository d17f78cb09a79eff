"""Who served each task, and when: the one definition used by ``executor analyze`` (after the
flight, on the logged tracks) and by the monitor (during it, sample by sample).

The definition is the one the STL formula judges (:mod:`planning.specs`). A target q is
satisfied when ◇_[0,N−n] ⋁_d □_[0,n] p_d ∈ box_q (eq. 3e), a blade side s when
◇_[0,N−n] ⋁_d □_[0,n] (p_d ∈ coverage_s ∧ n_s·(p_d − s_s) ∈ (Γ_bla − ε, Γ_bla + ε)) (eq. 3f),
with n = round(T/Ts) for the dwell T_ins or the sweep time T_bla, on the grid t_k = k·Ts. So on
that grid:

- a *run* of drone d in unit u is a maximal sequence of consecutive samples k with p_d(t_k)
  strictly inside u (:meth:`planning.replan.TaskUnit.inside`, the same test as the robustness
  sign of the predicates);
- u is *served* by the first drone (among those capable of it) whose run reaches n + 1 samples:
  the earliest completion k_done = j + n over all drones and runs, j the run's first sample
  (ties: the mission's vehicle order). ``start`` = t_j, ``done_at`` = t_{k_done}; ``duration``
  is that whole run's length, (samples − 1)·Ts, which may exceed T;
- a unit nobody served reports the longest attempt (its drone, start and duration), not done.

A blade side needs one continuous run in the coverage band: coverage pieced together by two
drones, or by one drone leaving and coming back, is not a sweep (□ over one window).

Samples at arbitrary times (the monitor's statuses) are put on the grid by linear interpolation
between consecutive samples (:class:`GridResampler`), exactly as ``executor analyze`` resamples
the logged states (``numpy.interp``: held before the first sample, never extrapolated past the
last one), so the two see the same grid positions when they are fed the same samples. Only
k ∈ [0, N] counts (the formula's horizon).

Incremental use (the monitor, per status sample)::

    tracker = ServiceTracker(mission)           # once, at attach
    newly = tracker.update(vid, t_mission, p)   # per status sample, in time order per vehicle
    tracker.done()        # {unit id: (vehicle, done_at)}
    tracker.results()     # [TaskService ...], the same rows ``executor analyze`` prints

After the flight, :func:`task_service` gives the same rows from grid tracks.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning.mission import Mission
from planning.replan import TaskUnit, task_units
from planning.stl.signals import steps as to_steps


@dataclass(frozen=True)
class TaskService:
    """How one unit (target, or one side of a blade) was served."""

    task_id: str  # target id or blade id (the optimiser's task)
    side_id: str | None  # blade side id, None for a target
    required: float  # T_ins or T_bla (s)
    vehicle: str | None  # the drone that served it (not done: the longest attempt's, or None)
    start: float | None  # mission time of the run's first sample
    duration: float  # length of that run (s), (samples − 1)·Ts
    done_at: float | None = None  # mission time it counted as served (start + T on the grid)

    @property
    def unit(self) -> str:
        return self.side_id or self.task_id

    @property
    def done(self) -> bool:
        return self.done_at is not None


class GridResampler:
    """Samples (t, p) at any times, in time order -> grid samples (k, p(t_k)), t_k = k·Ts.

    Linear interpolation between consecutive samples; before the first sample the position is
    held (as ``numpy.interp``), after the last one nothing is produced until a later sample
    arrives. Grid samples outside [0, ``last_k``] are not produced. A sample not later than the
    previous one is ignored (returns nothing).
    """

    def __init__(self, ts: float, last_k: int | None = None) -> None:
        self.ts = ts
        self.last_k = last_k
        self.next_k = 0
        self._prev: tuple[float, np.ndarray] | None = None

    def add(self, t: float, p: Any) -> list[tuple[int, np.ndarray]]:
        p = np.asarray(p, dtype=float).reshape(3)
        if not (math.isfinite(t) and np.all(np.isfinite(p))):
            return []
        prev = self._prev
        if prev is not None and t <= prev[0]:
            return []
        self._prev = (t, p)
        k_hi = int(math.floor(t / self.ts + 1e-9))
        if self.last_k is not None:
            k_hi = min(k_hi, self.last_k)
        out: list[tuple[int, np.ndarray]] = []
        while self.next_k <= k_hi:
            k = self.next_k
            tk = k * self.ts
            if abs(t - tk) <= 1e-9 * max(1.0, abs(tk)) or prev is None or tk <= prev[0]:
                # on the sample itself, or before the first sample (held), or (never) before
                # the previous one
                pk = p if prev is None or abs(t - tk) <= 1e-9 * max(1.0, abs(tk)) else prev[1]
            else:
                w = (tk - prev[0]) / (t - prev[0])
                pk = prev[1] + w * (p - prev[1])
            out.append((k, pk))
            self.next_k += 1
        return out


@dataclass
class _Run:
    start: int  # first sample k
    last: int  # last sample k seen inside


class ServiceTracker:
    """Incremental task service on the mission grid (see the module docstring). Thread-safe.

    ``horizon``: the formula's T_N (default the mission's); samples after it do not count.
    ``on_done(vehicle, unit, done_at)`` is called (outside the lock) when a unit first becomes
    served.
    """

    def __init__(self, mission: Mission, horizon: float | None = None,
                 on_done: Callable[[str, str, float], None] | None = None) -> None:
        self.mission = mission
        self.ts = mission.ts
        self.last_k = to_steps(mission.horizon if horizon is None else horizon, self.ts)
        self.units: dict[str, TaskUnit] = task_units(mission)
        self._need = {uid: to_steps(u.duration, self.ts) + 1 for uid, u in self.units.items()}
        order = {vid: i for i, vid in enumerate(mission.vehicle_ids)}
        self._order = order
        self._capable = {uid: [v for v in mission.capable_vehicles(u.requires)]
                         for uid, u in self.units.items()}
        self._by_vehicle: dict[str, list[str]] = {vid: [] for vid in mission.vehicle_ids}
        for uid, vids in self._capable.items():
            for vid in vids:
                self._by_vehicle.setdefault(vid, []).append(uid)
        self._resamplers: dict[str, GridResampler] = {}
        self._open: dict[tuple[str, str], _Run] = {}  # (vehicle, unit) -> run in progress
        self._served: dict[str, tuple[int, int, str, int]] = {}  # unit -> (k_done, order, vid,
        #                                                           run start)
        self._served_len: dict[str, int] = {}  # unit -> samples of the serving run so far
        self._best: dict[str, tuple[int, int, str]] = {}  # unit -> (samples, -start, vid)
        self._best_start: dict[str, int] = {}
        self._lock = threading.Lock()
        self._on_done = on_done

    # ---- feeding -------------------------------------------------------------------------
    def update(self, vehicle: str, t: float, p: Any) -> list[str]:
        """Add a position sample of ``vehicle`` at mission time ``t`` (any time, in time order
        per vehicle); returns the units that became served with it."""
        with self._lock:
            rs = self._resamplers.get(vehicle)
            if rs is None:
                rs = self._resamplers[vehicle] = GridResampler(self.ts, self.last_k)
            newly: list[str] = []
            for k, pk in rs.add(t, p):
                newly += self._grid_locked(vehicle, k, pk)
        self._notify(vehicle, newly)
        return newly

    def add_block(self, vehicle: str, k0: int, p: Any) -> list[str]:
        """Add the grid samples p_vehicle(t_k), k = k0, k0 + 1, … (consecutive with what came
        before; one region test per unit for the whole block); returns the units that became
        served."""
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        with self._lock:
            newly = self._block_locked(vehicle, int(k0), p)
        self._notify(vehicle, newly)
        return newly

    def add_track(self, vehicle: str, p: np.ndarray) -> None:
        """A whole grid track p_vehicle(t_k), k = 0..len−1 (batch use, vectorised)."""
        p = np.asarray(p, dtype=float)
        n = min(len(p), self.last_k + 1)
        with self._lock:
            for uid in self._by_vehicle.get(vehicle, []):
                inside = self.units[uid].inside(p[:n]) if n else np.zeros(0, bool)
                k = 0
                flags = np.append(inside, False)
                while k < n:
                    if not flags[k]:
                        k += 1
                        continue
                    start = k
                    while flags[k]:
                        k += 1
                    self._close_run(vehicle, uid, _Run(start, k - 1))
        self._notify(vehicle, [])

    def _notify(self, vehicle: str, newly: list[str]) -> None:
        if self._on_done is not None:
            for uid in newly:
                self._on_done(vehicle, uid, self._t(self._served[uid][0]))

    def _grid_locked(self, vehicle: str, k: int, p: np.ndarray) -> list[str]:
        return self._block_locked(vehicle, k, np.asarray(p, dtype=float).reshape(1, 3))

    def _block_locked(self, vehicle: str, k0: int, p: np.ndarray) -> list[str]:
        ks = k0 + np.arange(len(p))
        keep = (ks >= 0) & (ks <= self.last_k) & np.all(np.isfinite(p), axis=1)
        if not np.any(keep):
            return []
        ks, p = ks[keep], p[keep]
        newly: list[str] = []
        for uid in self._by_vehicle.get(vehicle, []):
            inside = self.units[uid].inside(p)
            key = (vehicle, uid)
            run = self._open.get(key)
            for k, flag in zip(ks.tolist(), inside.tolist(), strict=True):
                if flag:
                    if run is None or k != run.last + 1:
                        if run is not None:
                            self._close_run(vehicle, uid, run)
                        run = _Run(k, k)
                    else:
                        run.last = k
                    if self._progress(vehicle, uid, run):
                        newly.append(uid)
                elif run is not None:
                    self._close_run(vehicle, uid, run)
                    run = None
            if run is None:
                self._open.pop(key, None)
            else:
                self._open[key] = run
        return newly

    def _progress(self, vehicle: str, uid: str, run: _Run) -> bool:
        """Record a run's growth; True when it makes ``uid`` served for the first time."""
        samples = run.last - run.start + 1
        need = self._need[uid]
        best = self._best.get(uid)
        cand = (samples, -run.start, vehicle)
        if best is None or (cand[0], cand[1]) > (best[0], best[1]):
            self._best[uid] = cand
            self._best_start[uid] = run.start
        served = self._served.get(uid)
        if served is not None and served[2] == vehicle and served[3] == run.start:
            self._served_len[uid] = max(self._served_len.get(uid, 0), samples)
            return False
        if samples < need:
            return False
        k_done = run.start + need - 1
        entry = (k_done, self._order.get(vehicle, 1 << 30), vehicle, run.start)
        if served is None or entry[:2] < served[:2]:
            self._served[uid] = entry
            self._served_len[uid] = samples
            return served is None
        return False

    def _close_run(self, vehicle: str, uid: str, run: _Run) -> None:
        self._progress(vehicle, uid, run)

    # ---- results -------------------------------------------------------------------------
    def _t(self, steps: int) -> float:
        """``steps``·Ts in seconds, rounded to the nanosecond (1.9, not 1.9000000000000001)."""
        return round(steps * self.ts, 9)

    def done(self) -> dict[str, tuple[str, float]]:
        """unit id -> (vehicle that served it, mission time it counted as served)."""
        with self._lock:
            return {uid: (s[2], self._t(s[0])) for uid, s in self._served.items()}

    def is_done(self, unit: str) -> bool:
        with self._lock:
            return unit in self._served

    def in_progress(self, vehicle: str) -> str | None:
        """A unit whose region ``vehicle`` is in now and that is not served yet, if any."""
        with self._lock:
            for (vid, uid) in self._open:
                if vid == vehicle and uid not in self._served:
                    return uid
        return None

    def results(self) -> list[TaskService]:
        """One row per unit (targets, then blade sides), as ``executor analyze`` reports."""
        out = []
        with self._lock:
            for uid, unit in self.units.items():
                side = unit.id if unit.kind == "side" else None
                served = self._served.get(uid)
                if served is not None:
                    k_done, _order, vid, start = served
                    length = self._served_len.get(uid, self._need[uid])
                    out.append(TaskService(unit.task, side, unit.duration, vid,
                                           self._t(start), self._t(length - 1),
                                           self._t(k_done)))
                    continue
                best = self._best.get(uid)
                if best is None:
                    out.append(TaskService(unit.task, side, unit.duration, None, None, 0.0))
                else:
                    samples, _neg_start, vid = best
                    out.append(TaskService(unit.task, side, unit.duration, vid,
                                           self._t(self._best_start[uid]),
                                           self._t(samples - 1)))
        return out


def task_service(mission: Mission, tracks: Mapping[str, Any],
                 horizon: float | None = None) -> list[TaskService]:
    """Who served each target and blade side (see the module docstring), from grid tracks:
    ``tracks[vid]`` a (K, 3) array of p(t_k), k = 0..K−1, or anything with such a ``.p``."""
    tracker = ServiceTracker(mission, horizon)
    for vid in mission.vehicle_ids:
        track = tracks.get(vid)
        if track is None:
            continue
        p = np.asarray(getattr(track, "p", track), dtype=float)
        if p.ndim == 2 and len(p):
            tracker.add_track(vid, p)
    return tracker.results()


def served_units(results: Iterable[TaskService]) -> dict[str, tuple[str, float]]:
    """{unit id: (vehicle, done_at)} of the served rows of :func:`task_service`."""
    return {r.unit: (r.vehicle, r.done_at) for r in results
            if r.done and r.vehicle is not None and r.done_at is not None}


__all__ = ["TaskService", "GridResampler", "ServiceTracker", "task_service", "served_units"]
