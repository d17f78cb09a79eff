"""STL engine: formula trees (``formula``) and their semantics, each in its own module.

* :mod:`planning.stl.formula`  — the syntax tree and fluent builder (predicates, ¬ ∧ ∨ ⇒ □ ◇ ○ U)
* :mod:`planning.stl.exact`    — exact robustness ρ (paper §4.2), numpy, signal at every t_k
* :mod:`planning.stl.smooth`   — smooth robustness ρ̃ (paper §4.3), numpy or CasADi
* :mod:`planning.stl.weighted` — the wSTL scales (paper §4.4, §5.4)
* :mod:`planning.stl.weighted_semantics` — wSTL robustness ^wρ, ^wρ̃ (exact and smooth, weighted)
* :mod:`planning.stl.signals`  — signals, intervals in steps, finite-trace clipping

See ``docs/stl_api.md`` for a summary of the API.
"""

from planning.stl.exact import Witness, binding_sample, robustness, robustness_signal
from planning.stl.formula import (
    Always,
    And,
    Eventually,
    Formula,
    HalfSpace,
    Implies,
    InBox,
    MinDistance,
    Next,
    Not,
    Or,
    OutsideBox,
    PlaneBand,
    Predicate,
    Until,
    always,
    conjunction,
    describe,
    disjunction,
    eventually,
    until,
)
from planning.stl.signals import Interval, Signals, steps
from planning.stl.smooth import smooth_robustness, smooth_robustness_signal
from planning.stl.weighted_semantics import (
    weighted_robustness,
    weighted_robustness_signal,
    weighted_smooth_robustness,
)

__all__ = [
    "Always",
    "And",
    "Eventually",
    "Formula",
    "HalfSpace",
    "Implies",
    "InBox",
    "Interval",
    "MinDistance",
    "Next",
    "Not",
    "Or",
    "OutsideBox",
    "PlaneBand",
    "Predicate",
    "Signals",
    "Until",
    "Witness",
    "always",
    "binding_sample",
    "conjunction",
    "describe",
    "disjunction",
    "eventually",
    "robustness",
    "robustness_signal",
    "smooth_robustness",
    "smooth_robustness_signal",
    "steps",
    "until",
    "weighted_robustness",
    "weighted_robustness_signal",
    "weighted_smooth_robustness",
]
