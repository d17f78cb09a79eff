"""Optimiser settings and results."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planning.mission import Mission

log = logging.getLogger(__name__)


@dataclass
class OptimizerOptions:
    """IPOPT and formulation settings (see the module docstring for why these defaults).

    Termination is by IPOPT's tolerances and iteration count (the same answer on a loaded
    machine); ``max_cpu_time`` is only a last resort, and a solve stopped by it says so in its
    status (``Maximum_CpuTime_Exceeded``).
    """

    max_iter: int = 300
    tol: float = 1e-4
    acceptable_tol: float = 1e-3
    acceptable_iter: int = 3  # stop after this many consecutive "acceptable" iterations
    max_cpu_time: float = 120.0
    hessian: str = "limited-memory"
    mu_strategy: str = "monotone"  # measured: fewer iterations than "adaptive" on eq. 5
    mu_linear_decrease: float = 0.1  # monotone barrier: μ ← 0.1 μ (IPOPT's 0.2: 21 → 19 it.)
    end_at_rest: bool = True
    margin_constraint: bool = False  # pass ρ̃ >= ζ to IPOPT as a constraint (see module doc)
    accel_change_weight: float = 0.0  # μ (s⁴/m): objective ρ̃ − μ Σ_k ‖a_{k+1} − a_k‖²
    stop_at_smooth: float | None = None  # stop IPOPT once ρ̃ reaches this value
    stop_at_exact: float | None = None  # stop IPOPT once the exact ρ of the iterate reaches it
    print_level: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class NLPSolution:
    """Result of one :meth:`TrajectoryOptimizer.solve`: per-drone p, v, a (K, 3) and figures.

    ``smooth_robustness`` is ρ̃ (eq. 5, or ^wρ̃ of eq. 6) of the returned samples, ``objective``
    what IPOPT maximised (ρ̃ minus the smoothness term, if any)."""

    p: dict[str, np.ndarray]
    v: dict[str, np.ndarray]
    a: dict[str, np.ndarray]
    smooth_robustness: float
    iterations: int
    solve_time: float
    status: str
    success: bool
    history: list[tuple[int, float]] = field(default_factory=list)  # (iteration, objective)
    objective: float = float("nan")


IterationCallback = Callable[[int, float, float], None]  # (iteration, ρ̃, primal infeasibility)
Pin = tuple[int, Any, Any, Any]  # (sample k, p_k | None, v_k | None, a_k | None)

ACTIVATION_OFFSET = 1e3  # m: ρ̃_q + (1 − active_q)·1e3 drops task q out of every soft-min


def _stable_windows(mission: Mission) -> bool:
    """Exact per-window shifts when λ_temporal × (the largest robustness spread the workspace
    allows) could underflow the shared window sums (see planning/stl/smooth.py)."""
    ws = mission.world.workspace
    spread = float(np.linalg.norm(ws.size)) + 1.0
    return mission.planner.lambdas.temporal * spread > 600.0


