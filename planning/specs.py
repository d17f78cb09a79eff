"""The mission's STL specification: paper eq. 2 with eq. 3a–3f, weighted as in eq. 6.

For the drones D (``vehicles``), tasks (``tasks``) and horizon N = T_N/Ts steps of a
:class:`MissionSpec`, with t_k = k·Ts and every interval in steps (round(t/Ts)):

    φ = ⋀_c ^{w_c} φ_c,   c ∈ {ws, obs, dis, tr, bla, hm}   (eq. 2 / eq. 6; φ_c = ⋀ of its specs)

    ws.d      = □_[0,N] p_d ∈ workspace                                  (3a: ⋀ of 6 half-spaces)
    obs.d     = □_[0,N] ⋀_q p_d ∉ obstacle_q                             (3b: ∉ box = ⋁ of the
                                                                          6 outward half-spaces)
    dis.d.m   = □_[0,N] ‖p_d − p_m‖ >= Γ_dis   for each pair d < m of D, and each d ∈ D against
                each fixed drone m (its positions a numeric array: a moving obstacle)   (3d)
    tr.q      = ◇_[0,N−n_ins] ⋁_{d ∈ D_q} □_[0,n_ins] p_d ∈ target_q         (3e)
    bla.s     = ◇_[0,N−n_bla] ⋁_{d ∈ D_b} □_[0,n_bla] (p_d ∈ coverage_s ∧
                n_s·(p_d − s_s) ∈ (Γ_bla − ε, Γ_bla + ε))   for each side s of blade b   (3f)
    hm.d      = □_[N−n_hm, N] p_d ∈ home_d                                     (see below)

with D_q = D ∩ mission.capable_vehicles(q.requires), n_ins = round(T_ins/Ts) (the target's
dwell), n_bla = round(T_bla/Ts), n_hm = round(T_hm/Ts), T_hm = ``mission.timing.home_hold``.
Windows [0, N − n] use max(N − n, 0) on short horizons.

Home (3c): eq. 2 literally asks ◇_[1,T_N] φ_hm ∧ □_[1,T_N−1](φ_hm ⇒ ○ φ_hm), which is met by a
drone still in its home box at t = 1 s and, read as an invariant, traps a drone that is home.
The intent, "return home and stay there", is encoded as being in the home box for the final T_hm
seconds: □_[N−n_hm, N] p_d ∈ home_d.

The weights (eq. 6) are ``mission.weights`` (or those given), one per category: the top-level
conjunction has one argument per non-empty category. With all weights equal the weighted
robustness equals the STL robustness (see :mod:`planning.stl.weighted`).

Restricted specs (replanning, reassignment): :meth:`MissionSpec.build` takes the drones to plan,
the tasks still to do, the horizon, and the fixed trajectories of the other drones (sliced from
``start_step``; the signals then start at t_{start_step}). Pairs of two fixed drones are not
part of the spec (nothing to decide).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning.mission import Mission, Weights
from planning.stl.exact import ExactEvaluator
from planning.stl.formula import (
    Always,
    And,
    Eventually,
    Formula,
    InBox,
    MinDistance,
    OutsideBox,
    PlaneBand,
    conjunction,
    disjunction,
)
from planning.stl.signals import Interval, signal_length, steps
from planning.stl.smooth import SmoothEvaluator

CATEGORIES = ("ws", "obs", "dis", "tr", "bla", "hm")


@dataclass(frozen=True)
class SubSpec:
    """A named sub-specification of eq. 2 (``name`` like ``"tr.T1"`` or ``"dis.uav1.uav2"``)."""

    name: str
    category: str
    formula: Formula
    vehicles: tuple[str, ...]
    task: str | None = None
    side: str | None = None


@dataclass(frozen=True)
class SubSpecRobustness:
    """Exact robustness of one sub-specification and its binding sample (the worst time)."""

    name: str
    category: str
    robustness: float
    worst_step: int
    worst_time: float
    vehicle: str | None

    @property
    def satisfied(self) -> bool:
        return self.robustness > 0


def _positions_array(value: Any) -> Any:
    """Accept a (K, 3) array, a CasADi matrix, or anything with a ``.p`` array (trajectory)."""
    p = getattr(value, "p", None)
    return p if p is not None else value


class MissionSpec:
    """The mission's formula φ and its named sub-specifications over one scope.

    Build with :meth:`build`. Evaluate with positions ``{vehicle id: (K, 3) array or K x 3 SX}``
    for the scope's drones (K = ``steps + 1``); fixed drones are added automatically (or
    overridden by entries of ``positions``, e.g. symbolic parameters).
    """

    def __init__(
        self,
        mission: Mission,
        vehicles: tuple[str, ...],
        tasks: tuple[str, ...],
        steps_: int,
        subspecs: tuple[SubSpec, ...],
        fixed: dict[str, np.ndarray],
        weights: Weights | None,
        start_step: int = 0,
    ) -> None:
        self.mission = mission
        self.vehicles = vehicles
        self.tasks = tasks
        self.steps = steps_
        self.subspecs = subspecs
        self.fixed = fixed
        self.weights = weights
        self.start_step = start_step
        self._by_name = {s.name: s for s in subspecs}
        self.formula = self._top_formula()
        #: built with ``home="settle"``: the same spec with the mission's own home window, by
        #: which every exact robustness of this spec is computed (the planner optimises the
        #: smooth robustness of the settle window, a plan is judged as a flight is)
        self.judged: MissionSpec | None = None

    # ---- construction ------------------------------------------------------------------------
    @classmethod
    def build(
        cls,
        mission: Mission,
        vehicles: Iterable[str] | None = None,
        tasks: Iterable[str] | None = None,
        horizon: float | None = None,
        fixed_positions: Mapping[str, Any] | None = None,
        start_step: int = 0,
        safety: bool = True,
        home: bool | str = True,
        weights: Weights | None = None,
    ) -> MissionSpec:
        """The spec for ``vehicles`` (default all not fixed), ``tasks`` (target ids, blade ids
        meaning every side of the blade, or blade side ids meaning that side alone; default
        all), over ``horizon`` seconds (default T_N); ``fixed_positions`` are the other drones'
        (K', 3) positions, used from ``start_step`` on (held at their last sample).
        ``home="settle"``: the planner's home specs, □_[N−n_hm−n_st, N] with n_st =
        round(T_st/Ts), T_st = ``mission.timing.home_settle``: the plan is home that much
        earlier, so that a drone trailing it is inside its box for the mission's own
        □_[N−n_hm, N] (the specs every flight is judged by); the exact robustness of such a
        spec is the mission's own (``judged``), its smooth robustness the settle window's."""
        fixed_in = dict(fixed_positions or {})
        known = set(mission.vehicle_ids)
        for vid in fixed_in:
            if vid not in known:
                raise ValueError(f"fixed_positions: unknown vehicle {vid!r}")
        if vehicles is None:
            vehicles = [v for v in mission.vehicle_ids if v not in fixed_in]
        scope = tuple(vehicles)
        for vid in scope:
            if vid not in known:
                raise ValueError(f"vehicles: unknown vehicle {vid!r}")
            if vid in fixed_in:
                raise ValueError(f"vehicles: {vid!r} is both planned and fixed")
        if not scope:
            raise ValueError("vehicles: a spec needs at least one planned drone")
        task_ids = tuple(mission.task_ids() if tasks is None else tasks)
        known_tasks = set(mission.task_ids()) | {s.id for b in mission.blades for s in b.sides}
        for tid in task_ids:
            if tid not in known_tasks:
                raise ValueError(f"tasks: unknown task {tid!r}")
        ts = mission.ts
        n = mission.timing.steps if horizon is None else steps(horizon, ts)
        if n < 1:
            raise ValueError(f"horizon {horizon} s is shorter than one sample ({ts} s)")
        fixed = {vid: _hold(np.asarray(_positions_array(p), float), start_step, n + 1)
                 for vid, p in fixed_in.items()}

        subs: list[SubSpec] = []
        if safety:
            subs += _safety_specs(mission, scope, tuple(fixed), n)
        subs += _task_specs(mission, scope, task_ids, n)
        if home:
            subs += _home_specs(mission, scope, n, settle=home == "settle")
        spec = cls(
            mission,
            scope,
            task_ids,
            n,
            tuple(subs),
            fixed,
            weights if weights is not None else mission.weights,
            start_step,
        )
        if home == "settle":
            spec.judged = cls.build(mission, scope, task_ids, n * ts, fixed_in, start_step,
                                    safety, True, weights)
        return spec

    def _top_formula(self) -> Formula:
        groups = []
        group_weights = []
        for cat in CATEGORIES:
            members = [s.formula for s in self.subspecs if s.category == cat]
            if members:
                groups.append(And(tuple(members), label=cat))
                group_weights.append(getattr(self.weights, cat) if self.weights else 1.0)
        if not groups:
            raise ValueError("the spec is empty (no safety, task or home specs)")
        return And(tuple(groups), weights=tuple(group_weights), label="mission")

    # ---- introspection -----------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return [s.name for s in self.subspecs]

    @property
    def length(self) -> int:
        """K = N + 1 samples the positions must have."""
        return self.steps + 1

    def subspec(self, name: str) -> SubSpec:
        return self._by_name[name]

    def category(self, category: str) -> list[SubSpec]:
        return [s for s in self.subspecs if s.category == category]

    def signals(self, positions: Mapping[str, Any]) -> dict[str, Any]:
        """Positions of the scope's drones plus the fixed drones, checked to K samples.

        An entry of ``positions`` for a fixed drone (e.g. a K x 3 CasADi parameter, so one NLP
        serves every replanning) overrides the array given at build time."""
        out: dict[str, Any] = {}
        for vid in self.vehicles:
            if vid not in positions:
                raise KeyError(f"no positions for vehicle {vid!r}")
            out[vid] = _positions_array(positions[vid])
        for vid, fixed in self.fixed.items():
            out[vid] = _positions_array(positions[vid]) if vid in positions else fixed
        k = signal_length(out)
        if k != self.length:
            raise ValueError(f"positions have {k} samples, the spec needs {self.length}")
        return out

    # ---- exact -------------------------------------------------------------------------------
    def robustness(self, positions: Mapping[str, Any], weighted: bool = False) -> float:
        """ρ_φ(x, t_0) (exact; ^wρ_φ if ``weighted``)."""
        if self.judged is not None:
            return self.judged.robustness(positions, weighted)
        ev = ExactEvaluator(self.signals(positions), weighted)
        return float(ev.values(self.formula, 0, 0)[0])

    def weighted_robustness(self, positions: Mapping[str, Any]) -> float:
        """^wρ_φ(x, t_0) with the category weights (eq. 6)."""
        return self.robustness(positions, weighted=True)

    def breakdown(self, positions: Mapping[str, Any]) -> list[SubSpecRobustness]:
        """Exact robustness of every sub-specification with the time of its binding sample."""
        if self.judged is not None:
            return self.judged.breakdown(positions)
        ev = ExactEvaluator(self.signals(positions))
        out = []
        for s in self.subspecs:
            value = float(ev.values(s.formula, 0, 0)[0])
            w = ev.witness(s.formula, 0)
            vehicle = w.predicate.vehicle_ids[0] if w.predicate.vehicle_ids else None
            out.append(
                SubSpecRobustness(
                    s.name,
                    s.category,
                    value,
                    w.step,
                    round((self.start_step + w.step) * self.mission.ts, 9),
                    vehicle,
                )
            )
        return out

    def robustness_by_spec(self, positions: Mapping[str, Any]) -> dict[str, float]:
        """{sub-spec name: exact robustness at t_0}."""
        if self.judged is not None:
            return self.judged.robustness_by_spec(positions)
        ev = ExactEvaluator(self.signals(positions))
        return {s.name: float(ev.values(s.formula, 0, 0)[0]) for s in self.subspecs}

    # ---- smooth ------------------------------------------------------------------------------
    def smooth_robustness(
        self,
        positions: Mapping[str, Any],
        smoothing: Any = None,
        weighted: bool = False,
        tanh_gain: float | None = None,
        stable_windows: bool | None = None,
    ) -> Any:
        """ρ̃_φ(x, t_0) with λ = ``smoothing`` (default mission.planner.smoothing): a float for
        numpy positions, a CasADi scalar for SX/MX positions (the optimiser's objective).
        ``stable_windows``: see :mod:`planning.stl.smooth` (default: numpy yes, CasADi no)."""
        ev = self._smooth_evaluator(positions, smoothing, weighted, tanh_gain, stable_windows)
        return _scalar(ev, ev.evaluate(self.formula, 0, 0))

    def weighted_smooth_robustness(
        self,
        positions: Mapping[str, Any],
        smoothing: Any = None,
        tanh_gain: float | None = None,
        stable_windows: bool | None = None,
    ) -> Any:
        """^wρ̃_φ(x, t_0) (eq. 6 objective)."""
        return self.smooth_robustness(positions, smoothing, True, tanh_gain, stable_windows)

    def smooth_by_spec(
        self,
        positions: Mapping[str, Any],
        smoothing: Any = None,
        stable_windows: bool | None = None,
    ) -> dict[str, Any]:
        """{sub-spec name: ρ̃ at t_0} sharing one evaluator (floats or CasADi scalars)."""
        ev = self._smooth_evaluator(positions, smoothing, False, None, stable_windows)
        return {s.name: _scalar(ev, ev.evaluate(s.formula, 0, 0)) for s in self.subspecs}

    def approximation_gap(
        self, positions: Mapping[str, Any], smoothing: float | None = None
    ) -> float:
        """ρ_φ − ρ̃_φ at t_0 (numpy, exact per-window shifts): >= 0, the smoothing error that the
        margin ζ of eq. 5 must cover (paper §4.5: |ρ − ρ̃| <= ζ)."""
        exact = self.robustness(positions)
        numeric = {k: np.asarray(_positions_array(v), float) for k, v in positions.items()}
        return exact - float(self.smooth_robustness(numeric, smoothing, stable_windows=True))

    def _smooth_evaluator(
        self,
        positions: Mapping[str, Any],
        smoothing: float | None,
        weighted: bool,
        tanh_gain: float | None,
        stable_windows: bool | None,
    ) -> SmoothEvaluator:
        lam = self.mission.planner.lambdas if smoothing is None else smoothing
        return SmoothEvaluator(
            self.signals(positions), lam, weighted, tanh_gain, stable_windows=stable_windows
        )


def _scalar(ev: SmoothEvaluator, value: Any) -> Any:
    if ev.ops.symbolic:
        return value[0]
    return float(np.asarray(value).reshape(-1)[0])


def _hold(p: np.ndarray, start: int, length: int) -> np.ndarray:
    """p[start : start + length], holding the last sample if the array is shorter."""
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"fixed positions must be (K, 3), got {p.shape}")
    idx = np.minimum(np.arange(start, start + length), len(p) - 1)
    return p[idx].copy()


def _box_in(vehicle: str, box: Any) -> InBox:
    return InBox(vehicle, tuple(box.min), tuple(box.max))


def _safety_specs(
    mission: Mission, scope: Sequence[str], fixed: Sequence[str], n: int
) -> list[SubSpec]:
    whole = Interval(0, n)
    out = []
    for d in scope:
        ws = Always(_box_in(d, mission.world.workspace), whole, label=f"ws.{d}")
        out.append(SubSpec(f"ws.{d}", "ws", ws, (d,)))
    if mission.obstacles:
        for d in scope:
            outside = [OutsideBox(d, tuple(o.min), tuple(o.max), label=o.id)
                       for o in mission.obstacles]
            obs = Always(conjunction(*outside), whole, label=f"obs.{d}")
            out.append(SubSpec(f"obs.{d}", "obs", obs, (d,)))
    gamma = mission.safety.separation
    pairs = list(itertools.combinations(scope, 2)) + [(d, m) for d in scope for m in fixed]
    for d, m in pairs:
        dis = Always(MinDistance(d, m, gamma), whole, label=f"dis.{d}.{m}")
        out.append(SubSpec(f"dis.{d}.{m}", "dis", dis, (d, m)))
    return out


def _capable(mission: Mission, scope: Sequence[str], requires: Sequence[str], what: str) -> list:
    capable = [d for d in mission.capable_vehicles(requires) if d in scope]
    if not capable:
        raise ValueError(f"tasks: no drone among {list(scope)} can do {what}")
    return capable


def _task_specs(
    mission: Mission, scope: Sequence[str], task_ids: Sequence[str], n: int
) -> list[SubSpec]:
    ts = mission.ts
    out = []
    wanted = set(task_ids)
    for target in mission.targets:
        if target.id not in wanted:
            continue
        drones = _capable(mission, scope, target.requires, f"target {target.id!r}")
        dwell = steps(target.dwell, ts)
        visits = [Always(_box_in(d, target), Interval(0, dwell)) for d in drones]
        phi = Eventually(disjunction(*visits), Interval(0, max(n - dwell, 0)),
                         label=f"tr.{target.id}")
        out.append(SubSpec(f"tr.{target.id}", "tr", phi, tuple(drones), task=target.id))
    for blade in mission.blades:
        sides = [s for s in blade.sides if blade.id in wanted or s.id in wanted]
        if not sides:
            continue
        drones = _capable(mission, scope, blade.requires, f"blade {blade.id!r}")
        sweep = steps(blade.sweep_time, ts)
        lower, upper = blade.band
        for side in sides:
            sweeps = [
                Always(
                    conjunction(
                        _box_in(d, side.coverage),
                        PlaneBand(d, side.surface_point, side.normal, lower, upper),
                    ),
                    Interval(0, sweep),
                )
                for d in drones
            ]
            phi = Eventually(disjunction(*sweeps), Interval(0, max(n - sweep, 0)),
                             label=f"bla.{side.id}")
            out.append(
                SubSpec(f"bla.{side.id}", "bla", phi, tuple(drones), task=blade.id, side=side.id)
            )
    return out


def _home_specs(mission: Mission, scope: Sequence[str], n: int,
                settle: bool = False) -> list[SubSpec]:
    t_hold = mission.timing.home_hold + (mission.timing.home_settle if settle else 0.0)
    hold = min(steps(t_hold, mission.ts), n)
    out = []
    for d in scope:
        phi = Always(_box_in(d, mission.vehicle(d).home), Interval(n - hold, n), label=f"hm.{d}")
        out.append(SubSpec(f"hm.{d}", "hm", phi, (d,)))
    return out


def smooth_robustness_of(
    mission: Mission, positions: Mapping[str, Any], weighted: bool = False
) -> float:
    """ρ̃_φ(x, t_0) of the whole mission (eq. 2) on numeric (K, 3) positions (or trajectories)
    of every drone, K = N + 1, with the mission's λ per level (``mission.planner.lambdas``),
    evaluated with exact per-window shifts: the value eq. 5 constrains (ρ̃ >= ζ), to report next
    to the exact ρ. ``weighted``: ^wρ̃ of eq. 6 with ``mission.weights``."""
    spec = MissionSpec.build(mission)
    numeric = {k: np.asarray(_positions_array(v), float) for k, v in positions.items()}
    return float(spec.smooth_robustness(numeric, weighted=weighted and mission.weights is not None,
                                        stable_windows=True))
