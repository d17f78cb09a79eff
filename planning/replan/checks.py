"""Exact safety checks of replanned samples (ws/obs/dis, recovery from a violation)."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np

from planning.mission import Limits
from planning.replan.units import (
    SAFETY_CATEGORIES,
    TASK_CATEGORIES,
)
from planning.specs import MissionSpec
from planning.stl.signals import steps as to_steps

log = logging.getLogger(__name__)


class _Checks:
    """Exact checks of new samples (a part of :class:`Replanner`)."""

    # ---- checks ------------------------------------------------------------------------------
    def window_spec(self, vehicle_ids: Sequence[str], start_step: int, steps: int,
                    fixed: Mapping[str, np.ndarray], tasks: Sequence[str] = (),
                    home: bool = False, sides: Sequence[str] = ()) -> MissionSpec:
        """ψ over [start_step, start_step + steps] with the real fixed drones (exact checks);
        ``tasks``: unit ids (targets, blade sides) or blade ids."""
        task_ids = tuple(tasks) + tuple(s for s in sides if s not in tasks)
        return MissionSpec.build(self.mission, vehicles=tuple(vehicle_ids), tasks=task_ids,
                                 horizon=steps * self.mission.ts, fixed_positions=dict(fixed),
                                 start_step=start_step, safety=True, home=home)

    @staticmethod
    def split(by_spec: Mapping[str, float]) -> tuple[dict[str, float], dict[str, float]]:
        """(safety sub-specs ws/obs/dis, task sub-specs tr/bla) of a robustness breakdown."""
        safety = {k: v for k, v in by_spec.items() if k.split(".")[0] in SAFETY_CATEGORIES}
        tasks = {k: v for k, v in by_spec.items() if k.split(".")[0] in TASK_CATEGORIES}
        return safety, tasks

    def check_safety(self, vehicle_id: str, p: np.ndarray, start_step: int,
                     fixed: Mapping[str, np.ndarray]) -> tuple[bool, dict[str, float]]:
        """EXACT ρ of ws/obs/dis of positions ``p`` (samples start_step..) against ``fixed``
        (full (K, 3) arrays from t = 0, or (1, 3) held positions); ok iff all > 0, or the
        violated ones are recovered from (see :meth:`recovery`)."""
        p = np.asarray(p, float)
        spec = self.window_spec([vehicle_id], start_step, len(p) - 1, fixed)
        safety, _ = self.split(spec.robustness_by_spec({vehicle_id: p}))
        ok, _recovering = self.recovery(vehicle_id, p, spec, safety)
        return ok, safety

    def recovery(self, vehicle_id: str, p: np.ndarray, spec: MissionSpec,
                 safety: Mapping[str, float]) -> tuple[bool, dict[str, float]]:
        """(ok, {spec: ρ after the recovery}) for the safety sub-specs of ``spec`` on ``p``.

        ok iff every ws/obs/dis sub-spec is > 0 over the samples, or, for each that is not, the
        state at the splice (sample 0) already violated it, no sample of the first
        ``recovery_time`` seconds is worse than sample 0 by more than ``recovery_slack`` (the
        other drone keeps moving while the correction takes hold), and every sample after is
        > 0: the correction moves away from a violation it could not avoid (exact
        semantics). Holding there instead would stay in the violation."""
        bad = [name for name, r in safety.items() if r <= 0]
        if not safety:
            return False, {}
        if not bad:
            return True, {}
        n = len(p) - 1
        r = to_steps(self.settings.recovery_time, self.mission.ts)
        if n <= r:
            return False, {}
        from planning.stl.exact import ExactEvaluator

        ev = ExactEvaluator(spec.signals({vehicle_id: p}))
        out: dict[str, float] = {}
        for name in bad:
            phi = spec.subspec(name).formula
            child = getattr(phi, "child", None)
            if child is None:
                return False, {}
            vals = ev.values(child, 0, n)
            slack = self.settings.recovery_slack
            if vals[0] > 0 or vals[:r + 1].min() < vals[0] - slack or vals[r:].min() <= 0:
                return False, {}
            out[name] = float(vals[r:].min())
        return True, out

    def violated_at_start(self, vehicle_id: str, p0: np.ndarray, start_step: int,
                          fixed: Mapping[str, np.ndarray]) -> dict[str, float]:
        """{safety sub-spec: ρ <= 0 of its predicate at ``p0``} the state at the splice
        already violates (the optimiser lifts those by slack − ρ during the recovery)."""
        spec = self.window_spec([vehicle_id], start_step, 1, fixed)
        from planning.stl.exact import ExactEvaluator

        p = np.repeat(np.asarray(p0, float).reshape(1, 3), 2, 0)
        ev = ExactEvaluator(spec.signals({vehicle_id: p}))
        out = {}
        for sub in spec.subspecs:
            child = getattr(sub.formula, "child", None)
            if sub.category in SAFETY_CATEGORIES and child is not None:
                value = float(ev.values(child, 0, 0)[0])
                if value <= 0:
                    out[sub.name] = value
        return out

    @staticmethod
    def within(v: np.ndarray, a: np.ndarray, limits: Limits, tol: float = 1e-6) -> bool:
        """Every velocity sample and every acceleration but the last (it does not act) within
        ``limits``."""
        a = np.asarray(a)[:-1] if len(a) > 1 else np.asarray(a)
        return bool(np.all(v >= limits.velocity.lo - tol) and np.all(v <= limits.velocity.hi + tol)
                    and np.all(a >= limits.acceleration.lo - tol)
                    and np.all(a <= limits.acceleration.hi + tol))

