"""Task units (targets, blade sides) and their service windows on a trajectory."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from planning.mission import Blade, Mission, Target
from planning.stl.signals import steps as to_steps
from planning.trajectory import TaskVisit

log = logging.getLogger(__name__)


SAFETY_CATEGORIES = ("ws", "obs", "dis")
TASK_CATEGORIES = ("tr", "bla")


# ---- task units ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class TaskUnit:
    """A target (eq. 3e) or one blade side (eq. 3f): a region to stay in for ``duration`` s.

    ``id`` is the target id or the side id; ``task`` the target or blade id (the optimiser's
    task id). Inside: lo < p < hi (strictly) and, for a side, Γ_bla − ε < n·(p − s) < Γ_bla + ε.
    """

    id: str
    task: str
    kind: str  # "target" | "side"
    duration: float
    lo: np.ndarray
    hi: np.ndarray
    requires: tuple[str, ...]
    surface_point: np.ndarray | None = None
    normal: np.ndarray | None = None
    band: tuple[float, float] | None = None

    def inside(self, p: np.ndarray) -> np.ndarray:
        """Boolean mask over (K, 3) positions (or a bool for one (3,) position)."""
        p = np.asarray(p, dtype=float)
        one = p.ndim == 1
        q = p.reshape(-1, 3)
        mask = np.all((q > self.lo) & (q < self.hi), axis=1)
        if self.normal is not None and self.band is not None and self.surface_point is not None:
            dist = (q - self.surface_point) @ self.normal
            mask &= (dist > self.band[0]) & (dist < self.band[1])
        return bool(mask[0]) if one else mask


def task_units(mission: Mission) -> dict[str, TaskUnit]:
    """Every target and blade side of the mission by unit id."""
    out: dict[str, TaskUnit] = {}
    for t in mission.targets:
        out[t.id] = TaskUnit(t.id, t.id, "target", t.dwell, t.lo, t.hi, t.requires)
    for b in mission.blades:
        for s in b.sides:
            out[s.id] = TaskUnit(s.id, b.id, "side", b.sweep_time, s.coverage.lo,
                                 s.coverage.hi, b.requires,
                                 np.asarray(s.surface_point, float),
                                 np.asarray(s.normal, float), b.band)
    return out


def route_units(visits: Sequence[TaskVisit]) -> list[str]:
    """Unit ids of a route in order (a target visit → its id, a blade visit → its side id)."""
    out: list[str] = []
    for v in visits:
        uid = v.side_id if v.kind == "blade" and v.side_id else v.task_id
        if uid not in out:
            out.append(uid)
    return out


def unit_tasks(units: Sequence[TaskUnit]) -> tuple[str, ...]:
    """Optimiser task ids (target / blade ids) of ``units``, in order, without repeats."""
    out: list[str] = []
    for u in units:
        if u.task not in out:
            out.append(u.task)
    return tuple(out)


def longest_run(mask: np.ndarray) -> tuple[int, int]:
    """(start, length) of the longest run of True in ``mask`` (first one on ties)."""
    m = np.asarray(mask, bool).reshape(-1)
    if not m.any():
        return (0, 0)
    edges = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    lengths = np.flatnonzero(edges == -1) - starts
    i = int(np.argmax(lengths))  # the first of the longest
    return int(starts[i]), int(lengths[i])


def service_window(unit: TaskUnit, p: np.ndarray, ts: float) -> tuple[int, int] | None:
    """[k_start, k_end] of the longest run of samples of ``p`` inside ``unit`` if it lasts the
    unit's duration (at least round(T/Ts) + 1 samples, as □_[0, n] in :mod:`planning.specs`)."""
    start, length = longest_run(unit.inside(p))
    if length >= to_steps(unit.duration, ts) + 1:
        return start, start + length - 1
    return None


def relaxed_mission(mission: Mission) -> Mission:
    """The mission with every vehicle's nominal limits replaced by its ``replan_limits``."""
    vehicles = tuple(v.model_copy(update={"limits": v.replan_limits}) for v in mission.vehicles)
    return mission.model_copy(update={"vehicles": vehicles})



def _unit_rho(task_rho: Mapping[str, float]) -> dict[str, float]:
    """{unit id: ρ} from task sub-spec names ``tr.<target>`` / ``bla.<side>``."""
    return {name.split(".", 1)[1]: r for name, r in task_rho.items()}


def _sides(units: Sequence[TaskUnit]) -> tuple[str, ...]:
    """Side ids among ``units`` (sorted)."""
    return tuple(sorted(u.id for u in units if u.kind == "side"))


def _unit_visits(mission: Mission, tasks: Sequence[str]) -> list[TaskVisit]:
    """Visits for ``route_guess``: targets in order, a blade as all its sides."""
    out: list[TaskVisit] = []
    for tid in tasks:
        task: Target | Blade | None = next((t for t in mission.targets if t.id == tid), None)
        if task is not None:
            out.append(TaskVisit(tid, "target", 0.0, 0.0, 0.0))
            continue
        blade = next(b for b in mission.blades if b.id == tid)
        for side in blade.sides:
            out.append(TaskVisit(tid, "blade", 0.0, 0.0, 0.0, side_id=side.id))
    return out

