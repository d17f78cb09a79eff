"""Smooth robustness ρ̃_φ (paper §4.3), for numpy arrays and CasADi symbols from one code path.

    soft-min  min_i ρ_i ≈ −(1/λ) log Σ_i e^{−λ ρ_i}                (log-sum-exp, LSE)
    soft-max  max_i ρ_i ≈ Σ_i ρ_i e^{λ ρ_i} / Σ_i e^{λ ρ_i}          (weighted average)

applied recursively with the rules of :mod:`planning.stl.exact` (¬ is −ρ̃, ○ is a shift, U uses
the soft-min/max in its definition). Both approximations never exceed the true min / max, so
for formulas without ¬ (or ⇒) ρ̃_φ <= ρ_φ (sound: ρ̃ > 0 implies satisfaction); both tend to
the exact value as λ → ∞ (LSE within log(n)/λ of the min).

λ may differ per level (:class:`Smoothing`: predicates, Boolean operators, temporal windows,
the top conjunction). Soundness holds for any choice: every node's soft value is at most the
exact min / max of its (already under-approximated) arguments. The bias is dominated by
plateaus — a drone hovering for n samples at the same distance from a face puts the LSE of a □
log(n)/λ below the min — so the windows and the top conjunction are where a larger λ pays.

Structure used for speed (the result is the same function as the plain recursion):

* Nested soft-mins flatten exactly: softmin(softmin(x_1..), softmin(y_1..)) = −1/λ log(Σe^{−λx} +
  Σe^{−λy}), so □ over a conjunction of half-spaces (an InBox has 6) is one LSE over faces x
  samples; per-sample sums E_k = Σ_faces e^{−λ(ρ_f(t_k) − g)} are computed once per
  (sub-formula, range) and every window of a □ sums them (sliding sums by doubling:
  O(log L) vector additions per window length L).
* Everything is whole column vectors (numpy 1-D or CasADi n x 1): no per-sample scalar loops
  except for □/◇ with non-uniform wSTL time weights (U loops over its interval offsets).

Overflow: each LSE/average is shifted by its argument min/max (m + log Σ e^{x−m} is exact).
A single window (e.g. every operator evaluated only at t_0) uses its own exact shift. A □ (◇)
evaluated at several t_k has two modes, the same function up to rounding:

* *shared* (default for CasADi): per-sample sums E_k share one shift g per sub-formula range
  (its min; max for ◇), so no term overflows and every window is a sum of E_k. A window whose
  values all exceed g by more than ~700/λ underflows; 1e-300 is added to the sums so the result
  stays finite and sound (LSE: below the true min; ◇: falls back to the range min). At λ = 10 that
  needs a 70 m robustness spread within one range, beyond a mission's geometry.
* *stable* (default for numpy, ``stable_windows=True`` for CasADi): every window gets its
  exact shift, by doubling over (shift, sum) pairs; never underflows, about 1.7x the CasADi
  nodes. Use it with CasADi when λ times the robustness spread of a sub-formula over the
  horizon exceeds ~700 (wind turbine: λ > ~100).

Distances use √(‖Δ‖² + δ²) − δ, δ = 1e-6 m (see :mod:`planning.stl.predicates`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning.stl import weighted as wstl
from planning.stl.backend import CasadiOps, NumpyOps, Vector, ops_for
from planning.stl.formula import (
    Always,
    And,
    Eventually,
    Formula,
    Implies,
    Next,
    Not,
    Or,
    Predicate,
    Until,
)
from planning.stl.predicates import SMOOTH_NORM_OFFSET, predicate_terms
from planning.stl.signals import Signals, clipped_window, signal_length

UNDERFLOW_GUARD = 1e-300
_BIG = 1e9  # padding leaf value: e^{−λ·1e9} = 0, neutral for the soft-min / soft-max


def _add(left: tuple, right: tuple) -> tuple:
    return tuple(x + y for x, y in zip(left, right, strict=True))


LEVELS = ("predicate", "boolean", "temporal", "top")


@dataclass(frozen=True)
class Smoothing:
    """λ per level of a formula (the paper's §4.3 uses one λ for every soft-min / soft-max).

    * ``predicate`` — inside a predicate and ⋀/⋁ of predicates: the faces of a box
      (p ∈ box = ⋀ of 6 half-spaces), p ∉ box (⋁ of 6), a band, ⋀ of the obstacles;
    * ``boolean``  — the other ⋀/⋁ (e.g. ⋁ over the drones that may serve a target);
    * ``temporal`` — □/◇ (and U) over their windows;
    * ``top``      — the root conjunction of the evaluated formula and the conjunctions nested
      directly in it (for a mission: the ⋀ over categories and sub-specifications, eq. 2).

    Every level's soft-min (LSE) and soft-max (weighted average) is at most the exact min / max
    whatever its λ, so ρ̃ <= ρ holds for any choice (for formulas without ¬); a larger λ brings
    that level closer to exact (LSE within log(n)/λ). Equal levels reproduce the single-λ
    semantics (and the flattening of nested soft-mins into one LSE).
    """

    predicate: float
    boolean: float
    temporal: float
    top: float

    def __post_init__(self) -> None:
        for name in LEVELS:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"smoothing λ must be positive, got {name}={value}")

    @classmethod
    def uniform(cls, lam: float) -> Smoothing:
        return cls(lam, lam, lam, lam)

    @classmethod
    def of(cls, value: float | Smoothing | Mapping[str, float]) -> Smoothing:
        """A :class:`Smoothing` from one λ, a mapping of levels, or a Smoothing."""
        if isinstance(value, Smoothing):
            return value
        if isinstance(value, Mapping):
            return cls(**{k: float(v) for k, v in value.items()})
        try:
            lam = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"smoothing λ must be positive, got {value!r}") from None
        if not (math.isfinite(lam) and lam > 0):
            raise ValueError(f"smoothing λ must be positive, got {value}")
        return cls.uniform(lam)

    @property
    def is_uniform(self) -> bool:
        return self.predicate == self.boolean == self.temporal == self.top

    def as_dict(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in LEVELS}


class SmoothEvaluator:
    """Smooth (optionally weighted) robustness of formulas over one set of signals."""

    def __init__(
        self,
        signals: Signals,
        smoothing: float | Smoothing | Mapping[str, float],
        weighted: bool = False,
        tanh_gain: float | None = None,
        ops: NumpyOps | CasadiOps | None = None,
        stable_windows: bool | None = None,
        offsets: Mapping[Formula, Any] | None = None,
    ) -> None:
        self.smoothing = Smoothing.of(smoothing)
        # ρ̃ of these nodes gets the (possibly symbolic) offset added — a value, or a function
        # (lo, hi) -> vector over samples lo..hi: a task's activation parameter,
        # ρ̃_q + (1 − active_q)·BIG, switches it out of every soft-min above it
        self.offsets = dict(offsets or {})
        self.ops = ops or ops_for(signals)
        self.positions = self.ops.positions(signals)
        self.length = signal_length(self.positions)
        self.lam = float(self.smoothing.predicate)  # default λ of the soft-min/max helpers
        self.weighted = weighted
        self._tanh_gain = float(tanh_gain) if tanh_gain is not None else None
        self._top: set[int] = set()
        # default: exact per-window shifts for numpy (cheap), shared sums for CasADi (fast graph)
        self.stable_windows = (not self.ops.symbolic) if stable_windows is None else stable_windows
        self._values: dict[tuple[int, int, int], Vector] = {}
        self._terms: dict[tuple[int, int, int, float, bool], list[Vector]] = {}
        self._keep: list[Formula] = []

    # ---- levels ------------------------------------------------------------------------------
    def mark_top(self, formula: Formula) -> None:
        """Make ``formula`` the root: it (if a ⋀) and the ⋀ nested directly in it get λ_top."""
        stack = [formula]
        while stack:
            node = stack.pop()
            if isinstance(node, And):
                self._top.add(id(node))
                self._keep.append(node)
                stack.extend(node.args)

    def level_lambda(self, node: Formula) -> float:
        """λ of the soft-min / soft-max that ``node`` itself applies (see :class:`Smoothing`)."""
        sm = self.smoothing
        if isinstance(node, Predicate):
            return sm.predicate
        if isinstance(node, And | Or):
            if id(node) in self._top:
                return sm.top
            if all(isinstance(a, Predicate) for a in node.args):
                return sm.predicate
            return sm.boolean
        if isinstance(node, Implies):
            return sm.boolean
        return sm.temporal

    def gain(self, node: Formula) -> float:
        """wSTL tanh gain k of ``node`` (default: its λ)."""
        return self._tanh_gain if self._tanh_gain is not None else self.level_lambda(node)

    def evaluate(self, formula: Formula, lo: int, hi: int) -> Vector:
        """ρ̃ of ``formula`` as the root (its top conjunction at λ_top) on samples lo..hi."""
        self.mark_top(formula)
        return self.values(formula, lo, hi)

    # ---- soft min / max ----------------------------------------------------------------------
    def softmin_elementwise(self, terms: list[Vector], lam: float | None = None) -> Vector:
        """Per sample: −1/λ log Σ_i e^{−λ t_i}, shifted by the per-sample min (exact)."""
        if len(terms) == 1:
            return terms[0]
        ops = self.ops
        lam = self.lam if lam is None else lam
        m = terms[0]
        for t in terms[1:]:
            m = ops.fmin(m, t)
        total = 0
        for t in terms:
            total = total + ops.exp(-lam * (t - m))
        return m - ops.log(total) / lam

    def softmax_elementwise(self, values: list[Vector], lam: float | None = None) -> Vector:
        """Per sample: Σ_i v_i e^{λ v_i} / Σ_i e^{λ v_i}, shifted by the per-sample max."""
        if len(values) == 1:
            return values[0]
        ops = self.ops
        lam = self.lam if lam is None else lam
        m = values[0]
        for v in values[1:]:
            m = ops.fmax(m, v)
        num, den = 0, 0
        for v in values:
            w = ops.exp(lam * (v - m))
            num = num + v * w
            den = den + w
        return num / den

    def softmin_reduce(self, x: Vector, lam: float | None = None) -> Any:
        """Scalar −1/λ log Σ_k e^{−λ x_k} over a vector."""
        ops = self.ops
        lam = self.lam if lam is None else lam
        if ops.length(x) == 1:
            return x
        m = ops.reduce_min(x)
        return m - ops.log(ops.reduce_sum(ops.exp(-lam * (x - m)))) / lam

    def softmax_reduce(self, x: Vector, lam: float | None = None) -> Any:
        """Scalar Σ x e^{λx} / Σ e^{λx} over a vector."""
        ops = self.ops
        lam = self.lam if lam is None else lam
        if ops.length(x) == 1:
            return x
        m = ops.reduce_max(x)
        w = ops.exp(lam * (x - m))
        return ops.reduce_sum(x * w) / ops.reduce_sum(w)

    # ---- evaluation --------------------------------------------------------------------------
    def values(self, node: Formula, lo: int, hi: int) -> Vector:
        """ρ̃_node(t_k) for k = lo..hi, as a vector of hi − lo + 1 entries."""
        key = (id(node), lo, hi)
        cached = self._values.get(key)
        if cached is None:
            cached = self._compute(node, lo, hi)
            if node in self.offsets:
                offset = self.offsets[node]
                cached = cached + (offset(lo, hi) if callable(offset) else offset)
            self._values[key] = cached
            self._keep.append(node)
        return cached

    def min_terms(self, node: Formula, lo: int, hi: int, lam: float | None = None,
                  inner: bool = False) -> list[Vector]:
        """Vectors whose per-sample soft-min at ``lam`` (default: the node's own λ) is ρ̃_node:
        nested conjunctions at the same λ flatten exactly into one LSE. A node with an offset
        is one term (its value, offset included) — except for its own evaluation
        (``inner``), whose terms are those of the node without its offset."""
        own = self.level_lambda(node)
        lam = own if lam is None else lam
        key = (id(node), lo, hi, lam, inner)
        cached = self._terms.get(key)
        if cached is not None:
            return cached
        flat = own == lam and (inner or node not in self.offsets)
        if isinstance(node, Predicate) and node.combine == "min" and flat:
            terms = predicate_terms(
                node, self.positions, self.ops, lo, hi, norm_offset=SMOOTH_NORM_OFFSET
            )
        elif isinstance(node, And) and not self._weighted_node(node) and flat:
            terms = [t for arg in node.args for t in self.min_terms(arg, lo, hi, lam)]
        else:
            terms = [self.values(node, lo, hi)]
        self._terms[key] = terms
        self._keep.append(node)
        return terms

    def _weighted_node(self, node: And | Or | Always | Eventually) -> bool:
        return self.weighted and not wstl.is_uniform(node.weights)

    def _compute(self, node: Formula, lo: int, hi: int) -> Vector:
        lam = self.level_lambda(node)
        if isinstance(node, Predicate):
            if node.combine == "min":
                return self.softmin_elementwise(self.min_terms(node, lo, hi, lam, True), lam)
            terms = predicate_terms(
                node, self.positions, self.ops, lo, hi, norm_offset=SMOOTH_NORM_OFFSET
            )
            return self.softmax_elementwise(terms, lam)
        if isinstance(node, Not):
            return -self.values(node.child, lo, hi)
        if isinstance(node, And):
            if self._weighted_node(node):
                return self.softmin_elementwise(self._scaled_arguments(node, lo, hi), lam)
            return self.softmin_elementwise(self.min_terms(node, lo, hi, lam, True), lam)
        if isinstance(node, Or):
            if self._weighted_node(node):
                return self.softmax_elementwise(self._scaled_arguments(node, lo, hi), lam)
            return self.softmax_elementwise([self.values(a, lo, hi) for a in node.args], lam)
        if isinstance(node, Implies):
            return self.values(node.as_disjunction, lo, hi)
        if isinstance(node, Always | Eventually):
            if self._weighted_node(node):
                return self._weighted_window(node, lo, hi)
            if isinstance(node, Always):
                return self._always(node, lo, hi)
            return self._eventually(node, lo, hi)
        if isinstance(node, Next):
            return self._next(node, lo, hi)
        if isinstance(node, Until):
            return self._until(node, lo, hi)
        raise TypeError(f"unknown formula node {type(node).__name__}")

    def _scaled_arguments(self, node: And | Or, lo: int, hi: int) -> list[Vector]:
        pos, neg = wstl.conjunction_scales(node.weights)  # type: ignore[arg-type]
        if isinstance(node, Or):
            pos, neg = neg, pos
        gain = self.gain(node)
        return [
            wstl.smooth_scaled(self.values(a, lo, hi), float(p), float(q), gain, self.ops.tanh)
            for a, p, q in zip(node.args, pos, neg, strict=True)
        ]

    # ---- temporal operators ------------------------------------------------------------------
    def _child_range(self, node: Always | Eventually, lo: int, hi: int) -> tuple[int, int]:
        last = self.length - 1
        return min(lo + node.interval.a, last), min(hi + node.interval.b, last)

    def _always(self, node: Always, lo: int, hi: int) -> Vector:
        ops, lam = self.ops, self.smoothing.temporal
        clo, chi = self._child_range(node, lo, hi)
        terms = self.min_terms(node.child, clo, chi, lam)
        if lo == hi:
            s0, s1 = clipped_window(lo, node.interval, self.length)
            flat = ops.concat([t[s0 - clo : s1 - clo + 1] for t in terms])
            return self._as_vector(self.softmin_reduce(flat, lam))
        if self.stable_windows:
            # leaves (m_k, s_k) with ρ̃(t_k) = m_k − log(s_k)/λ, m_k the per-sample min
            m = terms[0]
            for t in terms[1:]:
                m = ops.fmin(m, t)
            s = 0
            for t in terms:
                s = s + ops.exp(-lam * (t - m))
            m_w, s_w = self._sliding((m, s), self._combine_softmin, (_BIG, 1.0), node, lo, hi, clo)
            return m_w - ops.log(s_w) / lam
        g = ops.reduce_min(ops.concat(terms)) if len(terms) > 1 else ops.reduce_min(terms[0])
        per_sample = 0
        for t in terms:
            per_sample = per_sample + ops.exp(-lam * (t - g))
        (sums,) = self._sliding((per_sample,), _add, (0.0,), node, lo, hi, clo)
        return g - ops.log(sums + UNDERFLOW_GUARD) / lam

    def _eventually(self, node: Eventually, lo: int, hi: int) -> Vector:
        ops, lam = self.ops, self.smoothing.temporal
        clo, chi = self._child_range(node, lo, hi)
        x = self.values(node.child, clo, chi)
        if lo == hi:
            s0, s1 = clipped_window(lo, node.interval, self.length)
            return self._as_vector(self.softmax_reduce(x[s0 - clo : s1 - clo + 1], lam))
        if self.stable_windows:
            ones = ops.full(1.0, ops.length(x))
            _, num, den = self._sliding(
                (x, x, ones), self._combine_softmax, (-_BIG, 0.0, 0.0), node, lo, hi, clo
            )
            return num / den
        g_max, g_min = ops.reduce_max(x), ops.reduce_min(x)
        w = ops.exp(lam * (x - g_max))
        num, den = self._sliding((x * w, w), _add, (0.0, 0.0), node, lo, hi, clo)
        return (num + g_min * UNDERFLOW_GUARD) / (den + UNDERFLOW_GUARD)

    def _combine_softmin(self, left: tuple, right: tuple) -> tuple:
        """(m, s) of a soft-min block pair: m = min(m1, m2), s = Σ s_i e^{−λ(m_i − m)}."""
        ops, lam = self.ops, self.smoothing.temporal
        m = ops.fmin(left[0], right[0])
        s = left[1] * ops.exp(-lam * (left[0] - m)) + right[1] * ops.exp(-lam * (right[0] - m))
        return m, s

    def _combine_softmax(self, left: tuple, right: tuple) -> tuple:
        """(m, num, den) of a soft-max block pair, shifted by m = max(m1, m2)."""
        ops, lam = self.ops, self.smoothing.temporal
        m = ops.fmax(left[0], right[0])
        a1 = ops.exp(lam * (left[0] - m))
        a2 = ops.exp(lam * (right[0] - m))
        return m, left[1] * a1 + right[1] * a2, left[2] * a1 + right[2] * a2

    def _sliding(
        self,
        leaves: tuple,
        combine: Callable[[tuple, tuple], tuple],
        pad: tuple,
        node: Always | Eventually,
        lo: int,
        hi: int,
        clo: int,
    ) -> tuple:
        """Combine the per-sample ``leaves`` (indexed from clo) over each clipped window
        k + [a, b], k = lo..hi; ``combine`` is associative, ``pad`` its neutral leaf."""
        ops = self.ops
        last = self.length - 1
        a, length = node.interval.a, node.interval.length
        parts = []
        n_normal = min(hi, last - a) - lo + 1  # windows starting at or before the last sample
        if n_normal > 0:
            need = n_normal + length - 1
            have = ops.length(leaves[0])
            if have >= need:
                padded = tuple(x[0:need] for x in leaves)
            else:
                padded = tuple(
                    ops.concat([x, ops.full(v, need - have)])
                    for x, v in zip(leaves, pad, strict=True)
                )
            parts.append(self._sliding_doubling(padded, combine, n_normal, length))
        n_tail = hi - max(lo, last - a + 1) + 1
        if n_tail > 0:  # a window that starts past the end is the last sample alone
            parts.append(tuple(ops.full(ops.at(x, last - clo), n_tail) for x in leaves))
        if len(parts) == 1:
            return parts[0]
        return tuple(ops.concat([p[i] for p in parts]) for i in range(len(leaves)))

    @staticmethod
    def _sliding_doubling(
        x: tuple, combine: Callable[[tuple, tuple], tuple], n: int, length: int
    ) -> tuple:
        """y_r = combine over x_{r..r+length-1}, r < n, from blocks of 1, 2, 4, .. samples
        (O(log length) vector operations; x has n + length − 1 entries)."""
        if length == 1:
            return tuple(v[0:n] for v in x)
        blocks = {1: x}
        size = 1
        total = int(x[0].shape[0])
        while 2 * size <= length:
            prev = blocks[size]
            rows = total - (2 * size - 1)
            blocks[2 * size] = combine(
                tuple(v[0:rows] for v in prev), tuple(v[size : size + rows] for v in prev)
            )
            size *= 2
        out = None
        offset = 0
        while size >= 1:
            if length & size:
                part = tuple(v[offset : offset + n] for v in blocks[size])
                out = part if out is None else combine(out, part)
                offset += size
            size //= 2
        return out  # type: ignore[return-value]

    def _weighted_window(self, node: Always | Eventually, lo: int, hi: int) -> Vector:
        """□/◇ with per-offset wSTL weights: one scaled soft-min/max per output sample."""
        clo, chi = self._child_range(node, lo, hi)
        x = self.values(node.child, clo, chi)
        pos, neg = wstl.conjunction_scales(node.weights)  # type: ignore[arg-type]
        if isinstance(node, Eventually):
            pos, neg = neg, pos
        outputs = []
        for k in range(lo, hi + 1):
            s0, s1 = clipped_window(k, node.interval, self.length)
            n = s1 - s0 + 1
            seg = x[s0 - clo : s1 - clo + 1]
            scaled = wstl.smooth_scaled_vector(
                seg, pos[:n], neg[:n], self.gain(node), self.ops
            )
            lam = self.smoothing.temporal
            if isinstance(node, Always):
                outputs.append(self.softmin_reduce(scaled, lam))
            else:
                outputs.append(self.softmax_reduce(scaled, lam))
        return self.ops.concat(outputs)

    def _next(self, node: Next, lo: int, hi: int) -> Vector:
        last = self.length - 1
        clo, chi = min(lo + node.steps, last), min(hi + node.steps, last)
        x = self.values(node.child, clo, chi)
        n_out = hi - lo + 1
        have = chi - clo + 1
        if have == n_out:
            return x
        return self.ops.concat([x, self.ops.full(self.ops.at(x, have - 1), n_out - have)])

    def _until(self, node: Until, lo: int, hi: int) -> Vector:
        """softmax_{i ∈ [a,b]} softmin(ρ̃_2(t_{k+i}), softmin_{j ≤ i} ρ̃_1(t_{k+j})), vectorised
        over k with the running soft-min; samples past the end are padded with neutral values
        (+1e9 for the soft-min, −1e9 for the soft-max candidates)."""
        ops = self.ops
        last = self.length - 1
        a, b = node.interval.a, node.interval.b
        chi = min(hi + b, last)
        left = self.values(node.left, lo, chi)
        right = self.values(node.right, lo, chi)
        n_out = hi - lo + 1
        pad = n_out + b - (chi - lo + 1)
        if pad > 0:
            left_p = ops.concat([left, ops.full(_BIG, pad)])
            right_p = ops.concat([right, ops.full(-_BIG, pad)])
        else:
            left_p, right_p = left, right
        lam = self.smoothing.temporal
        running = left_p[0:n_out]
        candidates = []
        for i in range(b + 1):
            if i > 0:
                running = self.softmin_elementwise([running, left_p[i : i + n_out]], lam)
            if i >= a:
                candidates.append(self.softmin_elementwise([right_p[i : i + n_out], running],
                                                           lam))
        out = self.softmax_elementwise(candidates, lam)
        n_normal = min(hi, last - a) - lo + 1
        if n_normal == n_out:
            return out
        tail = []  # windows starting past the end: ρ̃_2(t_last) against ρ̃_1 over [k, last]
        for k in range(max(lo, last - a + 1), hi + 1):
            through = self.softmin_reduce(left[k - lo : last - lo + 1], lam)
            tail.append(self.softmin_reduce(ops.concat([right[last - lo : last - lo + 1],
                                                        through]), lam))
        parts = ([out[0:n_normal]] if n_normal > 0 else []) + tail
        return ops.concat(parts)

    def _as_vector(self, scalar: Any) -> Vector:
        return self.ops.concat([scalar]) if not self.ops.symbolic else scalar


def smooth_robustness(
    formula: Formula,
    signals: Signals,
    smoothing: float | Smoothing | Mapping[str, float],
    t: int = 0,
    weighted: bool = False,
    tanh_gain: float | None = None,
    stable_windows: bool | None = None,
) -> Any:
    """ρ̃_φ(x, t_k) at step ``t``: a float for numpy signals, a CasADi scalar for symbols."""
    ev = SmoothEvaluator(signals, smoothing, weighted, tanh_gain, stable_windows=stable_windows)
    if not 0 <= t < ev.length:
        raise ValueError(f"step {t} outside the signal 0..{ev.length - 1}")
    value = ev.evaluate(formula, t, t)
    if ev.ops.symbolic:
        return value[0]
    return float(np.asarray(value).reshape(-1)[0])


def smooth_robustness_signal(
    formula: Formula,
    signals: Signals,
    smoothing: float | Smoothing | Mapping[str, float],
    weighted: bool = False,
    tanh_gain: float | None = None,
    stable_windows: bool | None = None,
) -> Any:
    """ρ̃_φ(x, t_k) for k = 0..K-1: numpy (K,) or CasADi K x 1."""
    ev = SmoothEvaluator(signals, smoothing, weighted, tanh_gain, stable_windows=stable_windows)
    value = ev.evaluate(formula, 0, ev.length - 1)
    return value if ev.ops.symbolic else np.asarray(value, dtype=float).reshape(-1)
