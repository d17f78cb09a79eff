"""Weighted STL (wSTL) robustness (paper §4.4 and §5.4, eq. 6).

The paper's weighted conjunction is  min_i { ((1/2 − w̄_i) sign(ρ_i) + 1/2) ρ_i }  with normalised
weights w̄_i = w_i / Σ_j w_j: a satisfied argument is scaled by (1 − w̄_i), a violated one by w̄_i.
Read literally it does not reduce to STL for equal weights (n = 2 gives ρ/2), so each scale is
divided by its equal-weight value (1 − 1/n for ρ > 0, 1/n for ρ < 0):

    ^wρ_⋀ = min_i  s_i(ρ_i) ρ_i,   s_i(ρ) = P_i = (1 − w̄_i)/(1 − 1/n)  if ρ > 0
                                            Q_i = n·w̄_i                if ρ < 0

(n = 1: P = Q = 1). All weights equal gives P = Q = 1, i.e. the STL robustness exactly. The sign
of every argument, hence satisfaction, is unchanged; an important (large-w) argument has its
margin shrunk when satisfied and its violation amplified when violated, so the min focuses on it.

Disjunction is the De Morgan dual, ^wρ_⋁(φ_i) = −^wρ_⋀(¬φ_i) = max_i s_i(−ρ_i) ρ_i: a
high-priority alternative has its margin amplified. □_[a,b] / ◇_[a,b] use the same rules with one
weight per sample offset a..b (n = b − a + 1, normalised over the whole interval even where the
window is clipped at the end of the trace). Predicates and ¬ are unweighted; ⇒ is ¬φ1 ∨ φ2 with
equal weights; U is evaluated unweighted.

Smooth version: sign(ρ) is replaced by tanh(k ρ) with gain k (default k = λ):

    s̃_i(ρ) = (P_i + Q_i)/2 + (P_i − Q_i)/2 · tanh(k ρ)

then the soft-min / soft-max of :mod:`planning.stl.smooth` combine the scaled arguments.
With equal weights s̃ ≡ 1, so the weighted smooth robustness equals the smooth robustness.

This module holds the scales only (used by :mod:`planning.stl.exact` and
:mod:`planning.stl.smooth`); the weighted semantics themselves are in
:mod:`planning.stl.weighted_semantics`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def conjunction_scales(weights: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """(P, Q): the scales of satisfied (ρ > 0) and violated (ρ < 0) conjunction arguments."""
    w = np.asarray(weights, dtype=float)
    n = len(w)
    if n == 0 or np.any(w <= 0):
        raise ValueError(f"weights must be positive and non-empty, got {list(w)}")
    if n == 1:
        return np.ones(1), np.ones(1)
    w_bar = w / w.sum()
    positive = (1.0 - w_bar) / (1.0 - 1.0 / n)
    negative = n * w_bar
    return positive, negative


def is_uniform(weights: Sequence[float] | None) -> bool:
    """No weights, or all equal (then wSTL is plain STL)."""
    if weights is None:
        return True
    w = np.asarray(weights, dtype=float)
    return bool(np.all(w == w[0]))


def exact_scaled(rho: Any, positive: float, negative: float) -> Any:
    """s(ρ)·ρ with s = P if ρ > 0 else Q (numpy)."""
    return np.where(rho > 0, positive, negative) * rho


def smooth_scaled(rho: Any, positive: float, negative: float, gain: float, tanh: Any) -> Any:
    """s̃(ρ)·ρ with s̃ = (P + Q)/2 + (P − Q)/2·tanh(kρ)."""
    if positive == negative:
        return positive * rho
    return ((positive + negative) / 2 + (positive - negative) / 2 * tanh(gain * rho)) * rho


def smooth_scaled_vector(
    rho: Any, positive: np.ndarray, negative: np.ndarray, gain: float, ops: Any
) -> Any:
    """s̃_i(ρ_i)·ρ_i elementwise with per-entry scales (P_i, Q_i) (numpy or CasADi vector)."""
    if np.allclose(positive, negative, rtol=0, atol=0):
        return ops.constant(positive) * rho
    mid = ops.constant((positive + negative) / 2)
    half = ops.constant((positive - negative) / 2)
    return (mid + half * ops.tanh(gain * rho)) * rho
