"""Weighted STL semantics ^wρ and ^wρ̃ (paper §4.4, §5.4, eq. 6): the exact and the smooth
robustness with the wSTL scales of :mod:`planning.stl.weighted`."""

from __future__ import annotations

from typing import Any

import numpy as np

from planning.stl.exact import robustness, robustness_signal
from planning.stl.formula import Formula
from planning.stl.signals import Signals
from planning.stl.smooth import smooth_robustness


def weighted_robustness(formula: Formula, signals: Signals, t: int = 0) -> float:
    """Exact weighted robustness ^wρ_φ(x, t_k) at step ``t``."""
    return robustness(formula, signals, t, weighted=True)


def weighted_robustness_signal(formula: Formula, signals: Signals) -> np.ndarray:
    """Exact weighted robustness at every t_k."""
    return robustness_signal(formula, signals, weighted=True)


def weighted_smooth_robustness(
    formula: Formula,
    signals: Signals,
    smoothing: float,
    t: int = 0,
    tanh_gain: float | None = None,
) -> Any:
    """Smooth weighted robustness ^wρ̃_φ at step ``t``: float (numpy) or CasADi expression."""
    return smooth_robustness(
        formula, signals, smoothing, t, weighted=True, tanh_gain=tanh_gain
    )
