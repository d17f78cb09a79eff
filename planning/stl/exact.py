"""Exact (quantitative) robustness ρ_φ(x, t_k), paper §4.2, vectorised with numpy.

    ρ_p(t_k)        = μ(x(t_k))
    ρ_¬φ            = −ρ_φ
    ρ_{φ1 ∧ φ2}     = min(ρ_1, ρ_2)                ρ_{φ1 ∨ φ2} = max(ρ_1, ρ_2)
    ρ_{□_[a,b] φ}   = min_{k' ∈ k+[a,b]} ρ_φ(t_k')  ρ_{◇_[a,b] φ} = max_{k' ∈ k+[a,b]} ρ_φ(t_k')
    ρ_{○_n φ}       = ρ_φ(t_{k+n})
    ρ_{φ1 U_[a,b] φ2} = max_{k' ∈ k+[a,b]} min(ρ_2(t_k'), min_{k'' ∈ [k,k']} ρ_1(t_k''))

Windows past the end of the trace are clipped to the last sample (see :mod:`planning.stl.signals`).
With ``weighted=True`` the wSTL rules of :mod:`planning.stl.weighted` apply to weighted nodes.

The evaluator is demand-driven: a node is computed only on the sample range its parent needs
(ρ at t_0 of □_[0,N] φ needs φ on 0..N once, not the whole robustness signal of □).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning.stl import weighted as wstl
from planning.stl.backend import NumpyOps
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
from planning.stl.predicates import predicate_terms
from planning.stl.signals import Signals, signal_length


@dataclass(frozen=True)
class Witness:
    """The predicate sample that binds a robustness value: ρ_φ(t) = ±μ_pred(t_step) (weighted:
    up to the wSTL scales)."""

    predicate: Predicate
    step: int
    value: float


class ExactEvaluator:
    """Evaluates exact robustness of formulas over one set of signals (caching per node/range)."""

    def __init__(self, signals: Signals, weighted: bool = False) -> None:
        self.ops = NumpyOps()
        self.positions = self.ops.positions(signals)
        self.length = signal_length(self.positions)
        self.weighted = weighted
        self._cache: dict[tuple[int, int, int], np.ndarray] = {}
        self._keep: list[Formula] = []  # keep cached nodes alive so ids stay unique

    # ---- values ------------------------------------------------------------------------------
    def values(self, node: Formula, lo: int, hi: int) -> np.ndarray:
        """ρ_node(t_k) for k = lo..hi (0 <= lo <= hi < K)."""
        key = (id(node), lo, hi)
        cached = self._cache.get(key)
        if cached is None:
            cached = self._compute(node, lo, hi)
            self._cache[key] = cached
            self._keep.append(node)
        return cached

    def _compute(self, node: Formula, lo: int, hi: int) -> np.ndarray:
        if isinstance(node, Predicate):
            terms = predicate_terms(node, self.positions, self.ops, lo, hi)
            if len(terms) == 1:
                return np.asarray(terms[0], dtype=float)
            stack = np.vstack(terms)
            return stack.min(axis=0) if node.combine == "min" else stack.max(axis=0)
        if isinstance(node, Not):
            return -self.values(node.child, lo, hi)
        if isinstance(node, And | Or):
            stack = self._boolean_arguments(node, lo, hi)
            return stack.min(axis=0) if isinstance(node, And) else stack.max(axis=0)
        if isinstance(node, Implies):
            return self.values(node.as_disjunction, lo, hi)
        if isinstance(node, Always | Eventually):
            vals, _ = self._window_values(node, lo, hi)
            return vals.min(axis=1) if isinstance(node, Always) else vals.max(axis=1)
        if isinstance(node, Next):
            last = self.length - 1
            clo, chi = min(lo + node.steps, last), min(hi + node.steps, last)
            x = self.values(node.child, clo, chi)
            idx = np.minimum(np.arange(lo, hi + 1) + node.steps, last) - clo
            return x[idx]
        if isinstance(node, Until):
            return self._until(node, lo, hi)
        raise TypeError(f"unknown formula node {type(node).__name__}")

    def _boolean_arguments(self, node: And | Or, lo: int, hi: int) -> np.ndarray:
        """Rows: ρ_i on lo..hi, scaled by the wSTL scales when weighted."""
        stack = np.vstack([self.values(arg, lo, hi) for arg in node.args])
        if self.weighted and not wstl.is_uniform(node.weights):
            pos, neg = wstl.conjunction_scales(node.weights)  # type: ignore[arg-type]
            if isinstance(node, Or):
                pos, neg = neg, pos
            stack = wstl.exact_scaled(stack, pos[:, None], neg[:, None])
        return stack

    def _window_indices(self, node: Always | Eventually | Until, lo: int, hi: int):
        last = self.length - 1
        a, b = node.interval.a, node.interval.b
        clo, chi = min(lo + a, last), min(hi + b, last)
        raw = np.arange(lo, hi + 1)[:, None] + np.arange(a, b + 1)[None, :]
        valid = raw <= last
        valid[:, 0] = True  # a window starting past the end is the last sample alone
        return np.minimum(raw, last), valid, clo, chi

    def _window_values(self, node: Always | Eventually, lo: int, hi: int):
        """(n_out, L) window samples (scaled when weighted) and their absolute indices."""
        idx, valid, clo, chi = self._window_indices(node, lo, hi)
        x = self.values(node.child, clo, chi)
        vals = x[idx - clo]
        if self.weighted and not wstl.is_uniform(node.weights):
            pos, neg = wstl.conjunction_scales(node.weights)  # type: ignore[arg-type]
            if isinstance(node, Eventually):
                pos, neg = neg, pos
            vals = wstl.exact_scaled(vals, pos[None, :], neg[None, :])
            vals = np.where(valid, vals, np.inf if isinstance(node, Always) else -np.inf)
        return vals, idx

    def _until(self, node: Until, lo: int, hi: int) -> np.ndarray:
        last = self.length - 1
        chi = min(hi + node.interval.b, last)
        left = self.values(node.left, lo, chi)
        right = self.values(node.right, lo, chi)
        ks = np.arange(lo, hi + 1)
        running = np.full(len(ks), np.inf)
        best = np.full(len(ks), -np.inf)
        for i in range(node.interval.b + 1):
            j = np.minimum(ks + i, last) - lo
            running = np.minimum(running, left[j])
            if i >= node.interval.a:
                best = np.maximum(best, np.minimum(right[j], running))
        return best

    # ---- binding sample ----------------------------------------------------------------------
    def witness(self, node: Formula, k: int) -> Witness:
        """Follow the arg-min / arg-max from ``node`` at step k down to a predicate sample."""
        if isinstance(node, Predicate):
            return Witness(node, k, float(self.values(node, k, k)[0]))
        if isinstance(node, Not):
            return self.witness(node.child, k)
        if isinstance(node, And | Or):
            stack = self._boolean_arguments(node, k, k)[:, 0]
            i = int(np.argmin(stack) if isinstance(node, And) else np.argmax(stack))
            return self.witness(node.args[i], k)
        if isinstance(node, Implies):
            return self.witness(node.as_disjunction, k)
        if isinstance(node, Always | Eventually):
            vals, idx = self._window_values(node, k, k)
            i = int(np.argmin(vals[0]) if isinstance(node, Always) else np.argmax(vals[0]))
            return self.witness(node.child, int(idx[0, i]))
        if isinstance(node, Next):
            return self.witness(node.child, min(k + node.steps, self.length - 1))
        if isinstance(node, Until):
            return self._until_witness(node, k)
        raise TypeError(f"unknown formula node {type(node).__name__}")

    def _until_witness(self, node: Until, k: int) -> Witness:
        last = self.length - 1
        best, best_side, best_arg = -np.inf, "right", k
        running, running_arg = np.inf, k
        for i in range(node.interval.b + 1):
            j = min(k + i, last)
            lv = float(self.values(node.left, j, j)[0])
            if lv < running:
                running, running_arg = lv, j
            if i >= node.interval.a:
                rv = float(self.values(node.right, j, j)[0])
                cand = min(rv, running)
                if cand > best:
                    best = cand
                    best_side, best_arg = ("right", j) if rv <= running else ("left", running_arg)
        child = node.right if best_side == "right" else node.left
        return self.witness(child, best_arg)


def robustness(formula: Formula, signals: Signals, t: int = 0, weighted: bool = False) -> float:
    """ρ_φ(x, t_k) at step ``t`` (exact; wSTL if ``weighted``)."""
    ev = ExactEvaluator(signals, weighted)
    if not 0 <= t < ev.length:
        raise ValueError(f"step {t} outside the signal 0..{ev.length - 1}")
    return float(ev.values(formula, t, t)[0])


def robustness_signal(formula: Formula, signals: Signals, weighted: bool = False) -> np.ndarray:
    """ρ_φ(x, t_k) for every k = 0..K-1, shape (K,)."""
    ev = ExactEvaluator(signals, weighted)
    return ev.values(formula, 0, ev.length - 1).copy()


def binding_sample(
    formula: Formula, signals: Signals, t: int = 0, weighted: bool = False
) -> Witness:
    """The predicate and sample that determine ρ_φ(x, t_k) (the worst time for a □)."""
    ev = ExactEvaluator(signals, weighted)
    return ev.witness(formula, t)
