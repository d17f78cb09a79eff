"""The formula tree and its fluent builder."""

from __future__ import annotations

import pytest

from planning.stl import (
    Always,
    And,
    Eventually,
    HalfSpace,
    Implies,
    InBox,
    Interval,
    MinDistance,
    Next,
    Not,
    Or,
    PlaneBand,
    Until,
    conjunction,
    describe,
    steps,
)

A = InBox("a", (0, 0, 0), (1, 1, 1))
B = MinDistance("a", "b", 1.0)
C = HalfSpace("c", (1, 0, 0), 2.0)


def test_fluent_api_builds_the_tree():
    phi = (A & B & C).always(0, 5) | ~A.eventually(2, 4)
    assert isinstance(phi, Or)
    left, right = phi.args
    assert isinstance(left, Always) and left.interval == Interval(0, 5)
    assert isinstance(left.child, And) and left.child.args == (A, B, C)  # flattened
    assert isinstance(right, Not) and isinstance(right.child, Eventually)
    assert isinstance(A.implies(B), Implies)
    assert isinstance(A.next(2), Next) and A.next(2).steps == 2
    assert isinstance(A.until(B, 1, 3), Until)
    assert A.always(7).interval == Interval(0, 7)


def test_weighted_conjunction_is_not_flattened():
    inner = conjunction(A, B, weights=(1.0, 2.0))
    outer = conjunction(inner, C)
    assert isinstance(outer, And) and outer.args == (inner, C)


def test_introspection():
    phi = (A & B).always(0, 5).eventually(0, 10) & C.next(3)
    assert phi.vehicles() == {"a", "b", "c"}
    assert phi.horizon() == 15
    assert len(phi.predicates()) == 3
    text = describe(phi.named("mission"))
    assert text.startswith("mission=") and "□[0,5]" in text and "◇[0,10]" in text


def test_validation():
    with pytest.raises(ValueError, match="weights"):
        And((A, B), weights=(1.0,))
    with pytest.raises(ValueError, match="positive"):
        Or((A, B), weights=(1.0, -1.0))
    with pytest.raises(ValueError, match="weights"):
        A.always(0, 3, weights=(1.0, 1.0))
    with pytest.raises(ValueError):
        PlaneBand("a", (0, 0, 0), (0, 0, 0), 0.0, 1.0)
    with pytest.raises(ValueError):
        PlaneBand("a", (0, 0, 0), (1, 0, 0), 2.0, 1.0)
    with pytest.raises(ValueError):
        InBox("a", (0, 0), (1, 1))


def test_steps_rounds_to_samples():
    assert steps(1.0, 0.05) == 20
    assert steps(12.0, 0.05) == 240
    assert Interval.from_seconds(1.0, 1.5, 0.05) == Interval(20, 30)
