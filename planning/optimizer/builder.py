"""The NLP of eq. 5 / eq. 6 for one mission shape: built once, solved many times."""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections.abc import Collection, Mapping, Sequence
from typing import Any

import numpy as np

from planning.mission import Limits, Mission
from planning.optimizer import disk_cache
from planning.optimizer.guesses import (
    StateGuess,
)
from planning.optimizer.options import (
    ACTIVATION_OFFSET,
    OptimizerOptions,
    Pin,
    _stable_windows,
)
from planning.optimizer.solve import _IterationRecorder, _Solve
from planning.specs import MissionSpec
from planning.stl.formula import Or

log = logging.getLogger(__name__)


class TrajectoryOptimizer(_Solve):
    """The NLP of eq. 5 / eq. 6 for one mission shape, built once and solved many times.

    Shape = mission geometry, planned drones, tasks, number of steps N, which other drones are
    fixed (their positions are parameters), weighted or not and the spec parts (safety, home).
    Everything that varies per solve is an argument of :meth:`solve`: initial states, limits,
    pinned samples, fixed drones' positions, which tasks are active, final state, initial guess.

    ``task_ids``: target ids, blade ids (every side) or blade side ids. Each task sub-spec
    (tr.q, bla.s) has an activation parameter: ``solve(active=...)`` switches tasks off without
    rebuilding (ρ̃_q + (1 − a_q)·10³ leaves every soft-min above it), so one solver serves any
    subset of its tasks (attrition solvers are built at flight start).

    ``cache``: take the NLP's graph from the on-disk cache (:mod:`planning.optimizer.disk_cache`)
    and store it there once built; ``cached`` says whether it came from there.

    ``presence``: each planned drone d also has a presence parameter π_d and an obstacle
    parameter o_d (``solve(absent=...)``), so that one solver serves every loss set of its
    drones (a reassignment after any loss): an absent drone (π_d = 0) has its samples pinned
    at its last position through the bounds, its ws/obs/hm sub-specs and its disjuncts of the
    task sub-specs switched off (ρ̃ + (1 − π_d)·10³ resp. − (1 − π_d)·10³), and its
    separation from drone m kept only while m is present and d is an obstacle (o_d = 1: the
    survivors keep Γ_dis from it): dis.d.m is on iff e_d e_m (1 − (1 − π_d)(1 − π_m)) = 1,
    e = π + o. With every drone present the graph's value is the plain one's.
    """

    def __init__(
        self,
        mission: Mission,
        vehicle_ids: Sequence[str] | None = None,
        task_ids: Sequence[str] | None = None,
        steps: int | None = None,
        fixed_ids: Sequence[str] = (),
        weighted: bool = False,
        safety: bool = True,
        home: bool = True,
        options: OptimizerOptions | None = None,
        cache: bool = True,
        presence: bool = False,
        graph_only: bool = False,
    ) -> None:
        """Spec, decision-vector layout, graph (built or from the cache) and the IPOPT
        instance, in that order (long because the layout and the IPOPT options are one list
        each: split, they would be read in three places)."""
        import casadi as ca

        t0 = time.perf_counter()
        self.mission = mission
        self.options = options or OptimizerOptions()
        self.fixed_ids = tuple(fixed_ids)
        self.vehicle_ids = tuple(vehicle_ids or [v for v in mission.vehicle_ids
                                                 if v not in self.fixed_ids])
        self.steps = mission.timing.steps if steps is None else int(steps)
        self.weighted = weighted
        self.presence = bool(presence)
        self.ts = mission.ts
        self._lock = threading.Lock()
        n, k_len = self.steps, self.steps + 1
        dummy = {vid: np.zeros((k_len, 3)) for vid in self.fixed_ids}
        self.spec = MissionSpec.build(
            mission, vehicles=self.vehicle_ids, tasks=task_ids,
            horizon=n * self.ts, fixed_positions=dummy, safety=safety, home=home and "settle",
        )
        self.task_ids = self.spec.tasks
        self._safety, self._home = safety, home
        # the task sub-specs and their units (target id or side id), one activation each
        self._task_subs = [s for s in self.spec.subspecs if s.category in ("tr", "bla")]
        self.task_units = tuple(s.side or s.task for s in self._task_subs)  # type: ignore[misc]

        # decision vector: per drone [p (K×3), v (K×3), a (K×3)], column-major per block
        self._block = 9 * k_len
        self._slices: dict[str, tuple[slice, slice, slice]] = {}
        for i, vid in enumerate(self.vehicle_ids):
            base = i * self._block
            sl = tuple(slice(base + j * 3 * k_len, base + (j + 1) * 3 * k_len) for j in range(3))
            self._slices[vid] = sl  # type: ignore[assignment]
        self._safety_subs = [s for s in self.spec.subspecs if s.category in ("ws", "obs", "dis")]
        entry = disk_cache.key(disk_cache.mission_key(mission), repr((
            self.vehicle_ids, self.task_ids, self.steps, self.fixed_ids, weighted, safety, home,
            self.options.accel_change_weight, self.options.margin_constraint, self.presence)))
        if graph_only:
            # only the graph, into the on-disk cache unless it is there (:func:`cache_graph`)
            self.cached = disk_cache.contains(entry)
            if not self.cached:
                nlp_fn, self._rho_fn = self._graph()
                disk_cache.store(entry, {"nlp": nlp_fn.serialize(),
                                         "rho": self._rho_fn.serialize()})
            self.graph_time = self.build_time = time.perf_counter() - t0
            return
        cached = disk_cache.load(entry) if cache else None
        self.cached = cached is not None
        if cached is not None:
            nlp_fn = ca.Function.deserialize(cached["nlp"])
            self._rho_fn = ca.Function.deserialize(cached["rho"])
        else:
            nlp_fn, self._rho_fn = self._graph()
            if cache:
                disk_cache.store(entry, {"nlp": nlp_fn.serialize(),
                                         "rho": self._rho_fn.serialize()})
        t_graph = time.perf_counter() - t0
        opts = self.options
        ipopt = {
            "hessian_approximation": opts.hessian,
            "mu_strategy": opts.mu_strategy,
            "mu_linear_decrease_factor": opts.mu_linear_decrease,
            "tol": opts.tol,
            "acceptable_tol": opts.acceptable_tol,
            "acceptable_iter": opts.acceptable_iter,
            "max_iter": opts.max_iter,
            "max_cpu_time": opts.max_cpu_time,
            "print_level": opts.print_level,
            "linear_solver": "mumps",
            "sb": "yes",
        }
        ipopt.update(opts.extra)
        # no multipliers are used: without them nlpsol does not build the gradient of the
        # Lagrangian w.r.t. x and p (measured: 1.15 s -> 0.39 s for a 5-drone reassignment)
        n_x, n_g, n_p = (int(nlp_fn.size1_in(0)), int(nlp_fn.size1_out(1)),
                         int(nlp_fn.size1_in(1)))
        self._callback = _IterationRecorder(n_x, n_g, n_p)
        self.solver = ca.nlpsol(
            "stl_nlp", "ipopt", nlp_fn,
            {"ipopt": ipopt, "print_time": False, "calc_lam_p": False, "calc_lam_x": False,
             "no_nlp_grad": True, "iteration_callback": self._callback,
             "error_on_fail": False},
        )
        self.last_solution_x: np.ndarray | None = None
        self.n_x, self.n_g, self.n_p = n_x, n_g, n_p
        self.graph_time = t_graph
        self.build_time = time.perf_counter() - t0
        log.info("NLP built: %d variables, %d constraints, graph %.2f s (%s), nlpsol %.2f s",
                 self.n_x, self.n_g, t_graph, "cached" if self.cached else "built",
                 self.build_time - t_graph)

    def _graph(self) -> tuple[Any, Any]:
        """The NLP's graph: (``nlp(x, p) -> (f, g)``, ``rho(x, p)``), f = −(ρ̃ − μ Σ‖Δa‖²)
        (eq. 5/6) and g the dynamics (and ρ̃ with ``margin_constraint``)."""
        import casadi as ca

        from planning.stl.smooth import SmoothEvaluator

        mission = self.mission
        k_len = self.steps + 1
        ts = self.ts
        x = ca.MX.sym("x", self._block * len(self.vehicle_ids))
        positions: dict[str, Any] = {}
        constraints = []
        smooth_acc = 0
        for vid in self.vehicle_ids:
            sl = self._slices[vid]
            p = ca.reshape(x[sl[0]], k_len, 3)
            v = ca.reshape(x[sl[1]], k_len, 3)
            a = ca.reshape(x[sl[2]], k_len, 3)
            positions[vid] = p
            constraints.append(ca.vec(p[1:, :] - p[:-1, :] - ts * v[:-1, :]
                                      - 0.5 * ts * ts * a[:-1, :]))
            constraints.append(ca.vec(v[1:, :] - v[:-1, :] - ts * a[:-1, :]))
            if self.options.accel_change_weight > 0:
                smooth_acc = smooth_acc + ca.sumsqr(a[1:, :] - a[:-1, :])
        params = []
        for vid in self.fixed_ids:
            sym = ca.MX.sym(f"fixed_{vid}", k_len, 3)
            positions[vid] = sym
            params.append(ca.vec(sym))
        active = ca.MX.sym("active", len(self._task_subs))
        params.append(active)
        # 1 where a task window (◇ of tr / bla) may start: 0 on a pinned prefix of virtual
        # samples, whose dwell in a box is not real
        may_start = ca.MX.sym("may_start", k_len)
        params.append(may_start)
        offsets: dict[Any, Any] = {}
        # with presence parameters a task no present drone may serve has every disjunct
        # at −10³ (see _presence_offsets): its switch-off lifts it by 2·10³
        off_scale = 2.0 if self.presence else 1.0
        for i, s in enumerate(self._task_subs):
            offsets[s.formula] = (1 - active[i]) * (off_scale * ACTIVATION_OFFSET)
            child = s.formula.child  # type: ignore[attr-defined]
            offsets[child] = (lambda lo, hi, m=may_start:
                              (m[lo:hi + 1] - 1) * ACTIVATION_OFFSET)
        # recovery from a violation the initial state already has: on the first samples
        # (grace_k = 1) the predicate of safety sub-spec i is lifted by excuse_i = slack − ρ_i(0),
        # so "never worse than now by more than slack" counts as satisfied there and the
        # other specs keep their weight in the soft-min (0 everywhere by default)
        grace = ca.MX.sym("grace", k_len)
        excuse = ca.MX.sym("excuse", len(self._safety_subs))
        params += [grace, excuse]
        for i, s in enumerate(self._safety_subs):
            child = s.formula.child  # type: ignore[attr-defined]
            offsets[child] = (lambda lo, hi, g=grace, e=excuse[i]: g[lo:hi + 1] * e)
        if self.presence:
            params += self._presence_offsets(offsets)
        # one MX graph of whole-vector operations (a few thousand nodes whatever N is): built
        # in ~0.1 s, and its gradient costs ~1.5 ms (an expanded SX graph: 1.4 s, 6.7 ms)
        evaluator = SmoothEvaluator(positions, mission.planner.lambdas, self.weighted,
                                    stable_windows=_stable_windows(mission), offsets=offsets)
        rho = evaluator.evaluate(self.spec.formula, 0, 0)[0]
        g = ca.vertcat(*constraints)
        if self.options.margin_constraint:
            g = ca.vertcat(g, rho)
        p_sym = ca.vertcat(*params)
        objective = rho - self.options.accel_change_weight * smooth_acc
        nlp = ca.Function("nlp", [x, p_sym], [-objective, g], ["x", "p"], ["f", "g"])
        return nlp, ca.Function("rho", [x, p_sym], [rho])

    def _presence_offsets(self, offsets: dict[Any, Any]) -> list[Any]:
        """The presence and obstacle parameters (π, o) and their offsets (see the class
        docstring); returns the parameters, in the order :meth:`_params` appends them."""
        import casadi as ca

        ids = self.vehicle_ids
        present = ca.MX.sym("present", len(ids))
        obstacle = ca.MX.sym("obstacle", len(ids))
        pi = {v: present[i] for i, v in enumerate(ids)}
        exists = {v: present[i] + obstacle[i] for i, v in enumerate(ids)}
        big = ACTIVATION_OFFSET

        def add(node: Any, value: Any) -> None:
            old = offsets.get(node)
            if old is None:
                offsets[node] = value
            elif callable(old):
                offsets[node] = (lambda lo, hi, f=old, c=value: f(lo, hi) + c)
            else:
                offsets[node] = old + value

        for s in self.spec.subspecs:
            if s.category in ("ws", "obs", "hm"):
                add(s.formula, (1 - pi[s.vehicles[0]]) * big)
            elif s.category == "dis" and all(v in pi for v in s.vehicles):
                d, m = s.vehicles
                on = exists[d] * exists[m] * (1 - (1 - pi[d]) * (1 - pi[m]))
                add(s.formula, (1 - on) * big)
            elif s.category in ("tr", "bla"):
                child = s.formula.child  # type: ignore[attr-defined]
                # the disjuncts in the order of s.vehicles (one drone: the child itself)
                branches = child.args if isinstance(child, Or) else (child,)
                for vid, branch in zip(s.vehicles, branches, strict=True):
                    add(branch, -(1 - pi[vid]) * big)
        return [present, obstacle]

    # ---- helpers -----------------------------------------------------------------------------
    def pack(self, guess: Mapping[str, StateGuess]) -> np.ndarray:
        x0 = np.zeros(self.n_x)
        for vid in self.vehicle_ids:
            g = guess[vid]
            sl = self._slices[vid]
            x0[sl[0]] = np.asarray(g.p, float).reshape(-1, order="F")
            x0[sl[1]] = np.asarray(g.v, float).reshape(-1, order="F")
            x0[sl[2]] = np.asarray(g.a, float).reshape(-1, order="F")
        return x0

    def unpack(self, x: np.ndarray) -> dict[str, StateGuess]:
        k_len = self.steps + 1
        out = {}
        for vid in self.vehicle_ids:
            sl = self._slices[vid]
            out[vid] = StateGuess(
                p=x[sl[0]].reshape(k_len, 3, order="F").copy(),
                v=x[sl[1]].reshape(k_len, 3, order="F").copy(),
                a=x[sl[2]].reshape(k_len, 3, order="F").copy(),
            )
        return out

    def active_units(self, active: Collection[str] | Mapping[str, bool] | None) -> set[str]:
        """The task units (targets, sides) switched on by ``active``: None = all; a collection
        of target / blade / side ids (a blade id means all its sides); or {id: bool}."""
        if active is None:
            return set(self.task_units)
        if isinstance(active, Mapping):
            active = [k for k, on in active.items() if on]
        wanted = set(active)
        return {u for u, s in zip(self.task_units, self._task_subs, strict=True)
                if u in wanted or s.task in wanted}

    def _params(self, fixed_positions: Mapping[str, np.ndarray] | None, start_step: int,
                active: set[str], first_start: int = 0,
                recover: Mapping[str, float] | None = None, grace_steps: int = 0,
                absent: Mapping[str, Any] | None = None) -> np.ndarray:
        k_len = self.steps + 1
        parts = []
        for vid in self.fixed_ids:
            if not fixed_positions or vid not in fixed_positions:
                raise ValueError(f"fixed drone {vid!r} needs its positions")
            arr = np.asarray(fixed_positions[vid], float).reshape(-1, 3)
            idx = np.minimum(np.arange(start_step, start_step + k_len), len(arr) - 1)
            parts.append(arr[idx].reshape(-1, order="F"))
        parts.append(np.array([1.0 if u in active else 0.0 for u in self.task_units]))
        parts.append((np.arange(k_len) >= first_start).astype(float))
        recover = recover or {}
        parts.append((np.arange(k_len) < grace_steps).astype(float) if recover
                     else np.zeros(k_len))
        parts.append(np.array([float(recover.get(s.name, 0.0)) for s in self._safety_subs]))
        if self.presence:
            absent = absent or {}
            parts.append(np.array([0.0 if v in absent else 1.0 for v in self.vehicle_ids]))
            parts.append(np.array([1.0 if v in absent and absent[v] is not None else 0.0
                                   for v in self.vehicle_ids]))
        return np.concatenate(parts)

    def _bounds(
        self,
        initial: Mapping[str, tuple[Sequence[float], Sequence[float]]],
        limits: Mapping[str, Limits],
        final: Mapping[str, tuple[Any, Any]] | None,
        pins: Mapping[str, Sequence[Pin]] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        k_len = self.steps + 1
        lbx = np.full(self.n_x, -np.inf)
        ubx = np.full(self.n_x, np.inf)
        for vid in self.vehicle_ids:
            sl = self._slices[vid]
            lim = limits[vid]
            p0, v0 = initial[vid]
            lo_v = np.repeat(lim.velocity.lo[None, :], k_len, 0)
            hi_v = np.repeat(lim.velocity.hi[None, :], k_len, 0)
            lo_a = np.repeat(lim.acceleration.lo[None, :], k_len, 0)
            hi_a = np.repeat(lim.acceleration.hi[None, :], k_len, 0)
            lo_p = np.full((k_len, 3), -np.inf)
            hi_p = np.full((k_len, 3), np.inf)
            v0c = np.clip(np.asarray(v0, float), lim.velocity.lo, lim.velocity.hi)
            lo_p[0] = hi_p[0] = np.asarray(p0, float)
            lo_v[0] = hi_v[0] = v0c
            lo_a[-1] = hi_a[-1] = 0.0  # a_N does not act on the horizon
            if final and vid in final:
                pf, vf = final[vid]
                if pf is not None:
                    lo_p[-1] = hi_p[-1] = np.asarray(pf, float)
                if vf is not None:
                    lo_v[-1] = hi_v[-1] = np.asarray(vf, float)
            elif self.options.end_at_rest:
                lo_v[-1] = hi_v[-1] = 0.0
            for k, pk, vk, ak in (pins or {}).get(vid, ()):
                if not 0 <= k < k_len:
                    raise ValueError(f"pin of {vid} at sample {k} outside 0..{k_len - 1}")
                for lo, hi, value in ((lo_p, hi_p, pk), (lo_v, hi_v, vk), (lo_a, hi_a, ak)):
                    if value is not None:
                        lo[k] = hi[k] = np.asarray(value, float)
            for blk, lo, hi in ((sl[0], lo_p, hi_p), (sl[1], lo_v, hi_v), (sl[2], lo_a, hi_a)):
                lbx[blk] = lo.reshape(-1, order="F")
                ubx[blk] = hi.reshape(-1, order="F")
        return lbx, ubx

    def smooth_robustness(self, x: np.ndarray, params: np.ndarray | None = None) -> float:
        """ρ̃ of a decision vector (``params`` default: no fixed drones, every task active)."""
        if params is None:
            params = self._params({}, 0, set(self.task_units), 0)
        return float(self._rho_fn(x, params))

    # ---- solve -------------------------------------------------------------------------------



# ---- cache of built solvers ---------------------------------------------------------------------

_CACHE: dict[str, TrajectoryOptimizer] = {}


def _shape_key(mission: Mission, **shape: Any) -> str:
    digest = hashlib.sha1(mission.model_dump_json().encode()).hexdigest()
    return digest + repr(sorted((k, repr(v)) for k, v in shape.items()))


def get_optimizer(
    mission: Mission,
    vehicle_ids: Sequence[str] | None = None,
    task_ids: Sequence[str] | None = None,
    steps: int | None = None,
    fixed_ids: Sequence[str] = (),
    weighted: bool = False,
    safety: bool = True,
    home: bool = True,
    options: OptimizerOptions | None = None,
    presence: bool = False,
) -> TrajectoryOptimizer:
    """A :class:`TrajectoryOptimizer` for this mission shape, built on first use and cached."""
    opts = options or OptimizerOptions()
    key = _shape_key(mission, vehicle_ids=tuple(vehicle_ids or ()), task_ids=tuple(
        task_ids or ()), steps=steps, fixed_ids=tuple(fixed_ids), weighted=weighted,
        safety=safety, home=home, options=opts, presence=bool(presence))
    opt = _CACHE.get(key)
    if opt is None:
        opt = TrajectoryOptimizer(mission, vehicle_ids, task_ids, steps, fixed_ids, weighted,
                                  safety, home, opts, presence=presence)
        _CACHE[key] = opt
    return opt


def cache_graph(
    mission: Mission,
    vehicle_ids: Sequence[str] | None = None,
    task_ids: Sequence[str] | None = None,
    steps: int | None = None,
    fixed_ids: Sequence[str] = (),
    weighted: bool = False,
    safety: bool = True,
    home: bool = True,
    options: OptimizerOptions | None = None,
    presence: bool = False,
) -> bool:
    """Put the NLP graph of this shape into the on-disk cache (:mod:`disk_cache`) unless it
    is there, without making the IPOPT instance (what a plan leaves for its flights); True
    if it was built now."""
    opt = TrajectoryOptimizer(mission, vehicle_ids, task_ids, steps, fixed_ids, weighted,
                              safety, home, options or OptimizerOptions(), presence=presence,
                              graph_only=True)
    return not opt.cached


def clear_cache() -> None:
    _CACHE.clear()




