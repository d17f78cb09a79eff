"""STL / wSTL formula trees (syntax only; semantics live in ``exact``, ``smooth``, ``weighted``).

Grammar (paper §4.1, §4.4), over discrete time t_k = k·Ts with intervals in sample steps:

    φ ::= p | ¬φ | ⋀ ^w φ_i | ⋁ ^w φ_i | φ1 ⇒ φ2 | □_[a,b] ^w φ | ◇_[a,b] ^w φ | ○_n φ
        | φ1 U_[a,b] φ2

Predicates are functions μ(p) of vehicle positions, true where μ >= 0:

* :class:`InBox`      p ∈ box:  min_j min(p_j − lo_j, hi_j − p_j)  (⋀ of 6 half-spaces)
* :class:`OutsideBox` p ∉ box:  max_j max(lo_j − p_j, p_j − hi_j)  (⋁ of 6 half-spaces, eq. 3b)
* :class:`MinDistance`  ‖p_d − p_m‖ − Γ                             (eq. 3d)
* :class:`PlaneBand`  n·(p − s) ∈ (lower, upper): min(dist − lower, upper − dist)  (eq. 3f)
* :class:`HalfSpace`  n·p − c

Fluent construction (stlpy-like)::

    inside = InBox("uav1", lo, hi)
    phi = inside.always(0, 20).eventually(0, 240) & ~OutsideBox("uav1", a, b)
    phi = (f1 | f2).implies(f3.next(1)) & f1.until(f2, 0, 10)

Weights (wSTL) are optional positive numbers on the arguments of ⋀/⋁ and on the sample offsets
of □/◇ (one per step of the interval); the unweighted semantics ignore them.
Nodes compare by identity (``eq=False``) so evaluators can cache per node.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

from planning.stl.signals import Interval, as_interval

Vec3 = tuple[float, float, float]


def _vec3(values: Iterable[float]) -> Vec3:
    out = tuple(float(v) for v in values)
    if len(out) != 3:
        raise ValueError(f"expected 3 components, got {len(out)}")
    return out  # type: ignore[return-value]


def _weights(weights: Iterable[float] | None, count: int, what: str) -> tuple[float, ...] | None:
    if weights is None:
        return None
    out = tuple(float(w) for w in weights)
    if len(out) != count:
        raise ValueError(f"{what}: {len(out)} weights for {count} arguments")
    if any(not w > 0 for w in out):
        raise ValueError(f"{what}: weights must be positive, got {out}")
    return out


@dataclass(frozen=True, eq=False)
class Formula:
    """Base of every node. ``label`` names a sub-formula (for breakdowns and printing)."""

    label: str | None = field(default=None, kw_only=True)

    # ---- fluent API -------------------------------------------------------------------------
    def __and__(self, other: Formula) -> Formula:
        return conjunction(self, other)

    def __or__(self, other: Formula) -> Formula:
        return disjunction(self, other)

    def __invert__(self) -> Formula:
        return Not(self)

    def implies(self, other: Formula) -> Formula:
        return Implies(self, other)

    def always(
        self, a: int | Interval = 0, b: int | None = None, weights: Iterable[float] | None = None
    ) -> Formula:
        """□_[a,b] self (steps); ``always(Interval(a, b))`` also works."""
        return Always(self, _interval(a, b), weights=weights)

    def eventually(
        self, a: int | Interval = 0, b: int | None = None, weights: Iterable[float] | None = None
    ) -> Formula:
        """◇_[a,b] self (steps)."""
        return Eventually(self, _interval(a, b), weights=weights)

    def next(self, steps: int = 1) -> Formula:
        """○ self: self at t_{k+steps}."""
        return Next(self, steps)

    def until(self, other: Formula, a: int | Interval = 0, b: int | None = None) -> Formula:
        """self U_[a,b] other."""
        return Until(self, other, _interval(a, b))

    def named(self, label: str) -> Formula:
        """A copy of this node carrying ``label``."""
        return replace(self, label=label)

    # ---- introspection ----------------------------------------------------------------------
    @property
    def children(self) -> tuple[Formula, ...]:
        return ()

    def walk(self) -> Iterable[Formula]:
        """This node and all its descendants, depth first."""
        yield self
        for child in self.children:
            yield from child.walk()

    def predicates(self) -> list[Predicate]:
        return [n for n in self.walk() if isinstance(n, Predicate)]

    def vehicles(self) -> set[str]:
        """Vehicle ids the formula reads."""
        return {v for p in self.predicates() for v in p.vehicle_ids}

    def horizon(self) -> int:
        """Steps of signal needed after t_k to evaluate at t_k (the formula's time bound)."""
        return 0


def _interval(a: int | Interval, b: int | None) -> Interval:
    if isinstance(a, Interval):
        return a
    if b is None:
        return as_interval(int(a))
    return Interval(int(a), int(b))


# ---- predicates ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Predicate(Formula):
    """An atomic proposition μ(x(t_k)) >= 0.

    ``combine`` says how its affine/metric *terms* make μ: ``"min"`` (μ = min of terms, a
    conjunction of half-spaces) or ``"max"`` (a disjunction); the terms are computed in
    :mod:`planning.stl.predicates`.
    """

    combine = "min"

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class _BoxPredicate(Predicate):
    """A predicate on one vehicle's position against the box [lo, hi]."""

    vehicle: str
    lo: Vec3
    hi: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", _vec3(self.lo))
        object.__setattr__(self, "hi", _vec3(self.hi))

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return (self.vehicle,)


@dataclass(frozen=True, eq=False)
class InBox(_BoxPredicate):
    """p_vehicle ∈ [lo, hi] (eq. 3a, 3c, 3e): μ = min_j min(p_j − lo_j, hi_j − p_j)."""

    combine = "min"


@dataclass(frozen=True, eq=False)
class OutsideBox(_BoxPredicate):
    """p_vehicle ∉ [lo, hi] (eq. 3b): μ = max_j max(lo_j − p_j, p_j − hi_j)."""

    combine = "max"


@dataclass(frozen=True, eq=False)
class MinDistance(Predicate):
    """‖p_vehicle − p_other‖ >= Γ (eq. 3d): μ = ‖p_vehicle − p_other‖ − Γ."""

    vehicle: str
    other: str
    gamma: float
    combine = "min"

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return (self.vehicle, self.other)


@dataclass(frozen=True, eq=False)
class PlaneBand(Predicate):
    """dist(p) = n·(p − s) ∈ (lower, upper) (eq. 3f): μ = min(dist − lower, upper − dist).

    ``normal`` is normalised to unit length, so dist is the signed distance to the plane.
    """

    vehicle: str
    point: Vec3
    normal: Vec3
    lower: float
    upper: float
    combine = "min"

    def __post_init__(self) -> None:
        n = _vec3(self.normal)
        norm = sum(c * c for c in n) ** 0.5
        if norm < 1e-12:
            raise ValueError("PlaneBand normal must be non-zero")
        object.__setattr__(self, "normal", tuple(c / norm for c in n))
        object.__setattr__(self, "point", _vec3(self.point))
        if not self.lower < self.upper:
            raise ValueError(f"PlaneBand needs lower < upper, got ({self.lower}, {self.upper})")

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return (self.vehicle,)


@dataclass(frozen=True, eq=False)
class HalfSpace(Predicate):
    """n·p_vehicle >= offset: μ = n·p − offset (n is used as given, not normalised)."""

    vehicle: str
    normal: Vec3
    offset: float = 0.0
    combine = "min"

    def __post_init__(self) -> None:
        object.__setattr__(self, "normal", _vec3(self.normal))

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return (self.vehicle,)


# ---- Boolean operators --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Not(Formula):
    """¬φ: ρ = −ρ_φ."""

    child: Formula

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.child,)

    def horizon(self) -> int:
        return self.child.horizon()


@dataclass(frozen=True, eq=False)
class And(Formula):
    """⋀_i ^{w_i} φ_i: ρ = min_i ρ_i (weighted: see :mod:`planning.stl.weighted`)."""

    args: tuple[Formula, ...]
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "args", tuple(self.args))
        if not self.args:
            raise ValueError("a conjunction needs at least one argument")
        object.__setattr__(self, "weights", _weights(self.weights, len(self.args), "And"))

    @property
    def children(self) -> tuple[Formula, ...]:
        return self.args

    def horizon(self) -> int:
        return max(c.horizon() for c in self.args)


@dataclass(frozen=True, eq=False)
class Or(Formula):
    """⋁_i ^{w_i} φ_i: ρ = max_i ρ_i."""

    args: tuple[Formula, ...]
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "args", tuple(self.args))
        if not self.args:
            raise ValueError("a disjunction needs at least one argument")
        object.__setattr__(self, "weights", _weights(self.weights, len(self.args), "Or"))

    @property
    def children(self) -> tuple[Formula, ...]:
        return self.args

    def horizon(self) -> int:
        return max(c.horizon() for c in self.args)


@dataclass(frozen=True, eq=False)
class Implies(Formula):
    """φ1 ⇒ φ2, evaluated as ¬φ1 ∨ φ2."""

    left: Formula
    right: Formula

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    @cached_property
    def as_disjunction(self) -> Or:
        return Or((Not(self.left), self.right))

    def horizon(self) -> int:
        return max(self.left.horizon(), self.right.horizon())


# ---- temporal operators -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Temporal(Formula):
    child: Formula
    interval: Interval
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "interval", as_interval(self.interval))
        object.__setattr__(
            self,
            "weights",
            _weights(self.weights, self.interval.length, type(self).__name__),
        )

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.child,)

    def horizon(self) -> int:
        return self.interval.b + self.child.horizon()


@dataclass(frozen=True, eq=False)
class Always(_Temporal):
    """□_[a,b] φ: ρ(t_k) = min_{k' ∈ k+[a,b]} ρ_φ(t_k')."""


@dataclass(frozen=True, eq=False)
class Eventually(_Temporal):
    """◇_[a,b] φ: ρ(t_k) = max_{k' ∈ k+[a,b]} ρ_φ(t_k')."""


@dataclass(frozen=True, eq=False)
class Next(Formula):
    """○_n φ: ρ(t_k) = ρ_φ(t_{k+n}) (clipped to the last sample)."""

    child: Formula
    steps: int = 1

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError("Next needs steps >= 0")

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.child,)

    def horizon(self) -> int:
        return self.steps + self.child.horizon()


@dataclass(frozen=True, eq=False)
class Until(Formula):
    """φ1 U_[a,b] φ2: ρ(t_k) = max_{k' ∈ k+[a,b]} min(ρ2(t_k'), min_{k'' ∈ [k,k']} ρ1(t_k''))."""

    left: Formula
    right: Formula
    interval: Interval

    def __post_init__(self) -> None:
        object.__setattr__(self, "interval", as_interval(self.interval))

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    def horizon(self) -> int:
        return self.interval.b + max(self.left.horizon(), self.right.horizon())


# ---- builders -----------------------------------------------------------------------------------


def _flatten(kind: type, args: Sequence[Formula]) -> tuple[Formula, ...]:
    out: list[Formula] = []
    for arg in args:
        if type(arg) is kind and arg.weights is None and arg.label is None:  # type: ignore[attr-defined]
            out.extend(arg.args)  # type: ignore[attr-defined]
        else:
            out.append(arg)
    return tuple(out)


def conjunction(
    *args: Formula, weights: Iterable[float] | None = None, label: str | None = None
) -> Formula:
    """⋀ args (unweighted, unlabelled nested conjunctions are flattened: min is associative)."""
    if weights is None:
        flat = _flatten(And, args)
        if len(flat) == 1 and label is None:
            return flat[0]
        return And(flat, label=label)
    return And(tuple(args), weights=tuple(weights), label=label)


def disjunction(
    *args: Formula, weights: Iterable[float] | None = None, label: str | None = None
) -> Formula:
    """⋁ args (unweighted nested disjunctions are flattened)."""
    if weights is None:
        flat = _flatten(Or, args)
        if len(flat) == 1 and label is None:
            return flat[0]
        return Or(flat, label=label)
    return Or(tuple(args), weights=tuple(weights), label=label)


def always(
    phi: Formula, interval: Interval | tuple[int, int] | int, weights: Iterable[float] | None = None
) -> Always:
    return Always(phi, as_interval(interval), weights=weights)


def eventually(
    phi: Formula, interval: Interval | tuple[int, int] | int, weights: Iterable[float] | None = None
) -> Eventually:
    return Eventually(phi, as_interval(interval), weights=weights)


def until(left: Formula, right: Formula, interval: Interval | tuple[int, int] | int) -> Until:
    return Until(left, right, as_interval(interval))


def describe(phi: Formula) -> str:
    """A one-line readable rendering of the tree."""
    name = f"{phi.label}=" if phi.label else ""
    if isinstance(phi, InBox):
        body = f"{phi.vehicle}∈box{list(phi.lo)}..{list(phi.hi)}"
    elif isinstance(phi, OutsideBox):
        body = f"{phi.vehicle}∉box{list(phi.lo)}..{list(phi.hi)}"
    elif isinstance(phi, MinDistance):
        body = f"‖{phi.vehicle}−{phi.other}‖≥{phi.gamma}"
    elif isinstance(phi, PlaneBand):
        body = f"dist({phi.vehicle})∈({phi.lower},{phi.upper})"
    elif isinstance(phi, HalfSpace):
        body = f"{list(phi.normal)}·{phi.vehicle}≥{phi.offset}"
    elif isinstance(phi, Not):
        body = f"¬{describe(phi.child)}"
    elif isinstance(phi, And | Or):
        sep = " ∧ " if isinstance(phi, And) else " ∨ "
        body = "(" + sep.join(describe(a) for a in phi.args) + ")"
    elif isinstance(phi, Implies):
        body = f"({describe(phi.left)} ⇒ {describe(phi.right)})"
    elif isinstance(phi, Always):
        body = f"□{phi.interval}{describe(phi.child)}"
    elif isinstance(phi, Eventually):
        body = f"◇{phi.interval}{describe(phi.child)}"
    elif isinstance(phi, Next):
        body = f"○{phi.steps}{describe(phi.child)}"
    elif isinstance(phi, Until):
        body = f"({describe(phi.left)} U{phi.interval} {describe(phi.right)})"
    else:  # pragma: no cover - new node types must be added here
        body = type(phi).__name__
    return name + body
