"""Sampled trajectories and plans: what the planner produces and the executor flies.

A trajectory of drone d is the sequence (t_k, p_k, v_k, a_k, ψ_k), k = 0..N, t_k = k·Ts, in the
mission ENU frame (paper §3.1: ^d p, ^d v, ^d a per axis; ψ the heading).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planning.mission import Mission


@dataclass
class VehicleTrajectory:
    """One drone's samples: ``t`` (K,), ``p``/``v``/``a`` (K, 3) ENU, ``yaw`` (K,) rad."""

    vehicle_id: str
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    yaw: np.ndarray

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float)
        self.p = np.asarray(self.p, dtype=float).reshape(-1, 3)
        self.v = np.asarray(self.v, dtype=float).reshape(-1, 3)
        self.a = np.asarray(self.a, dtype=float).reshape(-1, 3)
        self.yaw = np.asarray(self.yaw, dtype=float).reshape(-1)
        k = len(self.t)
        for name in ("p", "v", "a", "yaw"):
            if len(getattr(self, name)) != k:
                raise ValueError(f"trajectory {self.vehicle_id}: {name} has "
                                 f"{len(getattr(self, name))} samples, t has {k}")

    @property
    def ts(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    def sample(self, time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(p, v, a, ψ) at ``time`` by linear interpolation, held at the ends."""
        time = float(np.clip(time, self.t[0], self.t[-1]))
        p = np.array([np.interp(time, self.t, self.p[:, j]) for j in range(3)])
        v = np.array([np.interp(time, self.t, self.v[:, j]) for j in range(3)])
        a = np.array([np.interp(time, self.t, self.a[:, j]) for j in range(3)])
        yaw_unwrapped = np.unwrap(self.yaw)
        yaw = float(np.interp(time, self.t, yaw_unwrapped))
        yaw = float(np.arctan2(np.sin(yaw), np.cos(yaw)))
        return p, v, a, yaw


@dataclass
class TaskVisit:
    """A task in a drone's route: arrival and the [start, end] of its dwell or sweep."""

    task_id: str
    kind: str  # "target" | "blade"
    arrival: float
    start: float
    end: float
    side_id: str | None = None


@dataclass
class Plan:
    """A complete, self-contained plan: the mission, the assignment and the trajectories."""

    mission: Mission
    trajectories: dict[str, VehicleTrajectory]
    assignment: dict[str, list[TaskVisit]] = field(default_factory=dict)
    feasible: bool = False
    weighted: bool = False
    robustness: float = float("nan")
    specs: dict[str, float] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    version: int = 1
