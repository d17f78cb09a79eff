"""Predicate terms μ(p(t_k)) on a sample range, shared by every semantics.

A predicate is the min (``combine == "min"``) or max (``"max"``) of a few *terms*, each a vector
over samples lo..hi:

* InBox:      p_j − lo_j, hi_j − p_j  (j = x, y, z)                     min
* OutsideBox: lo_j − p_j, p_j − hi_j                                     max
* MinDistance: ‖p_d − p_m‖ − Γ                                           single term
* PlaneBand:  n·(p − s) − lower, upper − n·(p − s)                       min
* HalfSpace:  n·p − offset                                               single term

The distance for the smooth semantics is √(‖Δ‖² + δ²) − δ with δ = ``norm_offset`` (1e-6 m):
differentiable at Δ = 0 and never above ‖Δ‖, so soundness is kept; exact semantics use δ = 0.
"""

from __future__ import annotations

from typing import Any

from planning.stl.backend import CasadiOps, NumpyOps, Vector
from planning.stl.formula import HalfSpace, InBox, MinDistance, OutsideBox, PlaneBand, Predicate

SMOOTH_NORM_OFFSET = 1e-6


def predicate_terms(
    pred: Predicate,
    positions: dict[str, Any],
    ops: NumpyOps | CasadiOps,
    lo: int,
    hi: int,
    norm_offset: float = 0.0,
) -> list[Vector]:
    """The term vectors of ``pred`` over samples lo..hi (combine them with ``pred.combine``)."""

    def col(vehicle: str, axis: int) -> Vector:
        try:
            p = positions[vehicle]
        except KeyError:
            raise KeyError(f"no signal for vehicle {vehicle!r}") from None
        return ops.column(p, axis, lo, hi)

    if isinstance(pred, InBox):
        terms = []
        for j in range(3):
            c = col(pred.vehicle, j)
            terms += [c - pred.lo[j], pred.hi[j] - c]
        return terms
    if isinstance(pred, OutsideBox):
        terms = []
        for j in range(3):
            c = col(pred.vehicle, j)
            terms += [pred.lo[j] - c, c - pred.hi[j]]
        return terms
    if isinstance(pred, MinDistance):
        sq = 0
        for j in range(3):
            d = col(pred.vehicle, j) - col(pred.other, j)
            sq = sq + d * d
        if norm_offset > 0:
            dist = ops.sqrt(sq + norm_offset**2) - norm_offset
        else:
            dist = ops.sqrt(sq)
        return [dist - pred.gamma]
    if isinstance(pred, PlaneBand):
        dist = 0
        for j in range(3):
            if pred.normal[j] != 0.0:
                dist = dist + pred.normal[j] * (col(pred.vehicle, j) - pred.point[j])
        if isinstance(dist, int):  # pragma: no cover - normal is non-zero by construction
            raise ValueError("PlaneBand normal is zero")
        return [dist - pred.lower, pred.upper - dist]
    if isinstance(pred, HalfSpace):
        value = 0
        for j in range(3):
            if pred.normal[j] != 0.0:
                value = value + pred.normal[j] * col(pred.vehicle, j)
        if isinstance(value, int):
            value = ops.full(0.0, hi - lo + 1) + 0.0 * col(pred.vehicle, 0)
        return [value - pred.offset]
    raise TypeError(f"unknown predicate {type(pred).__name__}")
