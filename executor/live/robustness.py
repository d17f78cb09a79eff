"""The mission's robustness so far, sample by sample: "ρ if the mission ended now".

At grid sample k (t_k = k·Ts) each sub-specification of φ (:mod:`planning.specs`) is evaluated
as the spec built for the horizon t_k would be (``MissionSpec.build(horizon=t_k)``), with the
exact semantics, incrementally (each sample is looked at a bounded number of times):

- □_[0,N] μ (ws, obs, dis): min_{i ≤ k} μ(t_i);
- □_[N−h,N] μ (hm): min over the last h + 1 samples, i ∈ [k − min(h, k), k];
- ◇_[0,N−n] ⋁_d □_[0,n] μ_d (tr, bla): the best complete window, max_{j ≤ k−n} max_d
  min_{i ∈ [j, j+n]} μ_d(t_i); before the first window is complete (k < n) the windows are
  clipped at k, as the finite-trace semantics do: max_d min_{i ≤ k} μ_d(t_i).

So a task reads negative until a drone has stayed its dwell, the home specs until the drones
have been home for T_hm, and at k = N every value is exactly the flight's robustness
(``MissionSpec.robustness_by_spec`` on the same samples). μ of the non-temporal parts is computed
by :class:`planning.stl.exact.ExactEvaluator` on blocks of new samples, so the predicates have
one definition. Sub-specifications of another shape are reported as None.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from planning.specs import CATEGORIES, MissionSpec
from planning.stl.exact import ExactEvaluator
from planning.stl.formula import Always, Eventually, Formula, Next, Or, Until


def _static(f: Formula) -> bool:
    """No temporal operator below ``f``."""
    if isinstance(f, Always | Eventually | Next | Until):
        return False
    return all(_static(c) for c in getattr(f, "children", ()))


@dataclass
class _Spec:
    name: str
    category: str
    kind: str  # "prefix" | "trailing" | "eventually" | "unknown"
    children: list[Formula]  # μ formulas (one; or one per disjunct for "eventually")
    window: int = 0  # h (trailing) or n (eventually)
    # μ of each child from sample ``base`` on (only what later windows still need: memory is
    # bounded by the window, not the horizon)
    mu: list[np.ndarray] = field(default_factory=list)
    base: int = 0
    child_min: list[float] = field(default_factory=list)  # min μ so far per child
    value: float = math.nan  # prefix min / best complete window
    next_window: int = 0  # eventually: first window start not evaluated yet
    evaluated: int = 0  # samples whose μ is computed (k = 0..evaluated-1)


def _classify(name: str, category: str, f: Formula, n: int) -> _Spec:
    if isinstance(f, Always) and _static(f.child) and f.interval.b == n:
        if f.interval.a == 0:
            return _Spec(name, category, "prefix", [f.child])
        return _Spec(name, category, "trailing", [f.child], window=f.interval.b - f.interval.a)
    if isinstance(f, Eventually) and f.interval.a == 0:
        inner = f.child.args if isinstance(f.child, Or) and f.child.weights is None else (
            f.child,)
        if all(isinstance(c, Always) and c.interval.a == 0 and _static(c.child)
               for c in inner):
            widths = {c.interval.b for c in inner}
            if len(widths) == 1:
                return _Spec(name, category, "eventually", [c.child for c in inner],
                             window=widths.pop())
    return _Spec(name, category, "unknown", [])


class PrefixRobustness:
    """Incremental prefix robustness of every sub-specification of ``spec`` (module doc).

    Feed grid samples with :meth:`add` (k = 0, 1, 2, … with every vehicle of the spec), then
    :meth:`update` evaluates what was added (all of it, or a few sub-specifications per call);
    :meth:`values` and :meth:`summary` read it.
    """

    def __init__(self, spec: MissionSpec) -> None:
        if spec.fixed:
            raise ValueError("prefix robustness: a spec with fixed drones is not supported")
        self.spec = spec
        self.n = spec.steps
        self.vehicles = tuple(spec.vehicles)
        self._p = {vid: np.full((self.n + 1, 3), np.nan) for vid in self.vehicles}
        self.count = 0  # samples added (k = 0..count-1)
        self.specs = [_classify(s.name, s.category, s.formula, self.n) for s in spec.subspecs]
        for s in self.specs:
            s.mu = [np.zeros(0) for _ in s.children]
            s.child_min = [math.inf for _ in s.children]

    def add(self, k: int, positions: Mapping[str, Any]) -> None:
        """Grid sample k (must be ``count``; beyond N is ignored) of every vehicle."""
        if k != self.count:
            raise ValueError(f"sample {k} added after {self.count - 1}")
        if k > self.n:
            return
        for vid in self.vehicles:
            self._p[vid][k] = np.asarray(positions[vid], dtype=float)
        self.count += 1

    @property
    def evaluated(self) -> int:
        """Samples every sub-specification has been evaluated on."""
        return min((s.evaluated for s in self.specs), default=self.count)

    def update(self, max_specs: int | None = None, min_block: int = 1) -> bool:
        """Evaluate the samples added since each sub-specification's last evaluation; with
        ``max_specs``, only that many (those furthest behind), and only those at least
        ``min_block`` samples behind (the last samples of the horizon always), so the work of
        one call stays small and a caller on a busy thread can spread it over several calls
        (a call costs about the same for 1 or 20 new samples). True if anything was
        evaluated."""
        complete = self.count >= self.n + 1
        behind = sorted((s for s in self.specs if s.evaluated < self.count
                         and (complete or self.count - s.evaluated >= min_block)),
                        key=lambda s: s.evaluated)
        if max_specs is not None:
            behind = behind[:max_specs]
        for s in behind:
            self._update_spec(s)
        return bool(behind)

    def _update_spec(self, s: _Spec) -> None:
        lo, hi = s.evaluated, self.count - 1
        s.evaluated = hi + 1
        if s.kind == "unknown":
            return
        signals = {vid: p[lo:hi + 1] for vid, p in self._p.items()}
        ev = ExactEvaluator(signals)
        block = [np.asarray(ev.values(child, 0, hi - lo), dtype=float) for child in s.children]
        for i, vals in enumerate(block):
            s.child_min[i] = min(s.child_min[i], float(np.min(vals)))
        if s.kind == "prefix":
            s.value = s.child_min[0]
        elif s.kind == "trailing":  # keep the last h + 1 values
            keep = s.window + 1
            s.mu = [np.concatenate([s.mu[0], block[0]])[-keep:]]
            s.base = hi + 1 - len(s.mu[0])
        else:  # eventually: windows [j, j + n] for j = next_window .. min(hi, N) - n
            s.mu = [np.concatenate([mu, vals]) for mu, vals in zip(s.mu, block, strict=True)]
            n = s.window
            last_start = min(hi - n, self.n - n)
            if last_start >= s.next_window:
                a, b = s.next_window - s.base, last_start - s.base
                best = max(float(np.max(sliding_window_view(mu[a:b + n + 1], n + 1)
                                        .min(axis=1))) for mu in s.mu)
                s.value = best if math.isnan(s.value) else max(s.value, best)
                s.next_window = last_start + 1
                cut = s.next_window - s.base  # samples no window will use again
                s.mu = [mu[cut:] for mu in s.mu]
                s.base = s.next_window

    def values(self) -> dict[str, float | None]:
        """{sub-spec name: ρ of the prefix flown so far} (None: nothing yet / unknown shape);
        each value is at its own last evaluated sample (all the same after a full update)."""
        out: dict[str, float | None] = {}
        for s in self.specs:
            k = s.evaluated - 1
            if k < 0 or s.kind == "unknown":
                out[s.name] = None
            elif s.kind == "prefix":
                out[s.name] = s.value
            elif s.kind == "trailing":
                h = min(s.window, k)
                out[s.name] = float(np.min(s.mu[0][len(s.mu[0]) - (h + 1):]))
            elif math.isnan(s.value):  # eventually, no complete window yet: clipped at k
                out[s.name] = max(s.child_min)
            else:
                out[s.name] = s.value
        return out

    def summary(self) -> dict[str, Any]:
        """The ``/flight/robustness`` body: k, t, overall (min of all), one value per category
        (min of its specs; None if it has none) and every spec."""
        values = self.values()
        cats: dict[str, float | None] = {}
        for cat in CATEGORIES:
            members = [values[s.name] for s in self.specs if s.category == cat]
            known = [v for v in members if v is not None]
            cats[cat] = min(known) if known else None
        known_all = [v for v in values.values() if v is not None]
        k = self.evaluated - 1
        return {"k": k, "t": k * self.spec.mission.ts if k >= 0 else None,
                "overall": min(known_all) if known_all else None, **cats,
                "specs": [{"name": name, "value": v} for name, v in values.items()]}


__all__ = ["PrefixRobustness"]
