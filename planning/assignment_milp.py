"""The task-assignment MILP of paper eq. 4, written in cvxpy and solved by HiGHS through cvxpy.

Notation of :mod:`planning.assignment`: drone d has local vertices 0 = o_d (its source), 1 = h_d
(its sink, home) and 2, 3, … = the tasks it can serve; an edge (d, i, k) is i → k of drone d
(nothing leaves the sink, nothing enters the source). Variables per edge: z_ij|d ∈ {0, 1} and
the flow f_ij|d >= 0; per (drone, capable task): x_j|d; and the makespan M.

    minimise   M + γ Σ_d R_d,  R_d = Σ w_ij|d z_ij|d + Σ_j s_j|d x_j|d            (4a, balanced)
    s.t.       Σ_i z_ij|d = x_j|d,  Σ_k z_jk|d = x_j|d,  x_j|d ∈ [0, 1]          (4b)
               Σ_d x_j|d >= n_j,  x_j|d <= a_j|d                                  (4c)
               Σ_j z_{o_d j}|d = 1                                                (4d)
               Σ_j z_{j h_d}|d = 1                                                (4e)
               R_d <= M;  M >= M_lo                                               (makespan)
               Σ_j f_{o_d j}|d = Σ_j x_j|d,  Σ_i f_ij|d − Σ_k f_jk|d = x_j|d      (flow)
               [j ∈ T] z_ij|d <= f_ij|d <= c_ij|d z_ij|d                          (flow on z)

c_ij|d = τ_d − [i ∈ T] (τ_d: the tasks drone d can serve) and 0 into the sink: the flow counts
the tasks still to serve, so every route is one tour o_d → … → h_d (no subtours).

n_j = 1 for the tasks of this call (eq. 4c as the paper writes it) and a_j|d = 1 for its
drones; with n_j = 0, a_j|d = 0 a task or a drone is switched off, so one model of the
mission's whole fleet and task list serves every subset (a lost drone's survivors, the tasks
left).

One :class:`Eq4` is built per *shape* (which drone can serve which task, whether z is binary)
and cached: w, s, a, n and the bound M_lo are cvxpy Parameters (the problem is DPP),
so every later solve of the mission — attrition reassignment in flight, a replan, the planner
run twice — skips cvxpy's compilation and only maps the parameters onto the cached matrices.
The MIP start (the local-search tours) is handed to HiGHS through the
warm-start path of cvxpy's HIGHS interface (``solver_cache``, which calls
``Highs.setSolution``); the HiGHS options (gap, node limit, threads, seed) are passed through
cvxpy unchanged.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# HiGHS model status (cvxpy returns its enum name) → the assignment's status
_STATUS = {"kOptimal": "optimal", "kSolutionLimit": "node_limit", "kTimeLimit": "time_limit",
           "kInfeasible": "infeasible", "kIterationLimit": "iteration_limit"}
CACHE_SIZE = 32  # shapes kept (each a few hundred kB)


@dataclass(frozen=True)
class Shape:
    """The structure of an eq. 4 instance: drone d's local task vertex 2 + i is global task
    ``local_tasks[d][i]``; ``integer`` False gives the LP relaxation (z ∈ [0, 1])."""

    n_tasks: int
    local_tasks: tuple[tuple[int, ...], ...]
    integer: bool = True

    def edges(self) -> list[tuple[int, int, int]]:
        """(d, i, k) for every drone and local vertices i → k, i ≠ k, i ≠ h_d, k ≠ o_d."""
        out = []
        for d, mine in enumerate(self.local_tasks):
            n = 2 + len(mine)
            out += [(d, i, k) for i in range(n) for k in range(n) if i != k and i != 1 and k != 0]
        return out

    def x_pairs(self) -> list[tuple[int, int]]:
        """(d, q): drone d may serve global task q (the x_j|d variables, in order)."""
        return [(d, q) for d, mine in enumerate(self.local_tasks) for q in mine]


@dataclass
class Eq4Data:
    """The parameters of one solve: w_ij|d and s_j|d (s), the bound a_j|d of x_j|d (0 switches
    a drone or a task off), the demand n_j of eq. 4c (1: task j must be served, 0: not part of
    this call) and M_lo (s)."""

    w: np.ndarray
    s: np.ndarray
    allow: np.ndarray
    need: np.ndarray
    m_lo: float


@dataclass
class Eq4Result:
    """What HiGHS said: status, objective, bound, gap, work and the edge choice z."""

    status: str
    objective: float
    bound: float
    gap: float
    nodes: int
    lp_iterations: int
    z: np.ndarray | None  # None: HiGHS has no primal solution
    compile_time: float  # s: cvxpy's compilation (first solve of a shape) / parameter mapping
    solve_time: float  # s: HiGHS through cvxpy


def _incidence(rows: Sequence[int | None], n_rows: int) -> Any:
    """A 0/1 sparse matrix with a one in (rows[e], e) for every column e whose row is given."""
    import scipy.sparse as sp

    pairs = [(r, e) for e, r in enumerate(rows) if r is not None]
    data = np.ones(len(pairs))
    return sp.csr_matrix((data, ([r for r, _ in pairs], [e for _, e in pairs])),
                         shape=(n_rows, len(rows)))


class Eq4:
    """The cvxpy problem of eq. 4 for one :class:`Shape` (see the module docstring)."""

    def __init__(self, shape: Shape) -> None:
        import cvxpy as cp

        t0 = time.perf_counter()
        self.shape = shape
        edges, pairs = shape.edges(), shape.x_pairs()
        n_e, n_x, n_d = len(edges), len(pairs), len(shape.local_tasks)
        self.edges = edges
        x_of = {pair: j for j, pair in enumerate(pairs)}

        def task(d: int, local: int) -> int | None:  # x index of a local task vertex
            return x_of[(d, shape.local_tasks[d][local - 2])] if local >= 2 else None

        enters = _incidence([task(d, k) for d, _, k in edges], n_x)  # Σ_i z_ij|d per x_j|d
        leaves = _incidence([task(d, i) for d, i, _ in edges], n_x)  # Σ_k z_jk|d per x_j|d
        from_source = _incidence([d if i == 0 else None for d, i, _ in edges], n_d)
        into_sink = _incidence([d if k == 1 else None for d, _, k in edges], n_d)
        drone_of_edge = _incidence([d for d, _, _ in edges], n_d)
        drone_of_x = _incidence([d for d, _ in pairs], n_d)
        task_of_x = _incidence([q for _, q in pairs], shape.n_tasks)
        cap = np.array([0.0 if k == 1 else len(shape.local_tasks[d]) - (1.0 if i >= 2 else 0.0)
                        for d, i, k in edges])
        floor = np.array([1.0 if k >= 2 else 0.0 for _, _, k in edges])

        # z_ij|d edge used (binary, or in [0, 1] for the LP relaxation), f_ij|d >= 0 the flow,
        # x_j|d in [0, 1] drone d serves task j (bounds: HiGHS column bounds, not rows)
        self.z = (cp.Variable(n_e, boolean=True, name="z") if shape.integer
                  else cp.Variable(n_e, bounds=[0, 1], name="z"))
        self.f = cp.Variable(n_e, bounds=[0, None], name="f")
        self.x = cp.Variable(n_x, bounds=[0, 1], name="x")
        self.M = cp.Variable(name="M")  # makespan
        self.w = cp.Parameter(n_e, nonneg=True, name="w")  # w_ij|d, s
        self.s = cp.Parameter(n_x, nonneg=True, name="s")  # s_j|d, s
        self.gw = cp.Parameter(n_e, nonneg=True, name="gamma_w")  # γ w (DPP: no Parameter²)
        self.gs = cp.Parameter(n_x, nonneg=True, name="gamma_s")  # γ s
        self.m_lo = cp.Parameter(nonneg=True, name="M_lo")  # max_j min_d round trip
        self.allow = cp.Parameter(n_x, nonneg=True, name="a")  # x_j|d <= a_j|d ∈ {0, 1}
        self.need = cp.Parameter(shape.n_tasks, nonneg=True, name="n")  # Σ_d x_j|d >= n_j
        z, f, x, M = self.z, self.f, self.x, self.M
        route = drone_of_edge @ cp.multiply(self.w, z) + drone_of_x @ cp.multiply(self.s, x)
        self.constraints = {
            "4b in": enters @ z == x,
            "4b out": leaves @ z == x,
            "4b x<=a": x <= self.allow,
            "4c": task_of_x @ x >= self.need,
            "4d": from_source @ z == 1,
            "4e": into_sink @ z == 1,
            "makespan": route <= M,
            "makespan bound": M >= self.m_lo,
            "flow out of o_d": from_source @ f == drone_of_x @ x,
            "flow kept": (enters - leaves) @ f == x,
            "flow <= c z": f <= cp.multiply(cap, z),
            "flow >= z": f >= cp.multiply(floor, z),
        }
        objective = cp.Minimize(M + self.gw @ z + self.gs @ x)  # (4a), balanced
        self.problem = cp.Problem(objective, list(self.constraints.values()))
        self.lock = threading.Lock()
        self.build_time = time.perf_counter() - t0

    def solve(self, data: Eq4Data, gamma: float, start: Mapping[str, np.ndarray] | None,
              options: Mapping[str, Any], verbose: bool = False) -> Eq4Result:
        """Set the parameters, hand ``start`` (values of z, f, x, M) to HiGHS as its MIP start
        and solve with ``options`` (HiGHS option names) through cvxpy's HIGHS interface."""
        import cvxpy as cp
        import highspy

        with self.lock:
            t0 = time.perf_counter()
            self.w.value, self.s.value = np.asarray(data.w, float), np.asarray(data.s, float)
            self.gw.value, self.gs.value = gamma * self.w.value, gamma * self.s.value
            self.allow.value = np.asarray(data.allow, float)
            self.need.value = np.asarray(data.need, float)
            self.m_lo.value = float(data.m_lo)
            problem, chain, _inverse = self.problem.get_problem_data(cp.HIGHS)
            columns = problem["param_prob"].var_id_to_col
            n_col = problem["c"].shape[0]
            cache: dict[str, Any] = {}
            if start is not None:
                values = np.zeros(n_col)
                for var in (self.z, self.f, self.x, self.M):
                    c0 = columns[var.id]
                    values[c0:c0 + var.size] = np.ravel(start[var.name()], order="F")
                sol = highspy.HighsSolution()
                sol.col_value = values.tolist()
                sol.value_valid = True
                # cvxpy's warm start: HIGHS.solve_via_data calls setSolution with this solution
                cache[chain.solver.name()] = (None, None, {"model_status": "kOptimal",
                                                           "solution": sol})
            compile_time = time.perf_counter() - t0
            t1 = time.perf_counter()
            raw = chain.solver.solve_via_data(problem, start is not None, verbose, dict(options),
                                              solver_cache=cache)
            solve_time = time.perf_counter() - t1
        name = str(raw["model_status"])
        status = _STATUS.get(name, name.removeprefix("k").lower())
        info = raw["info"]
        solution = raw["solution"]
        z = None
        if solution.value_valid and int(info.primal_solution_status) != 0:
            c0 = columns[self.z.id]
            z = np.asarray(solution.col_value)[c0:c0 + self.z.size]
        is_mip = self.shape.integer
        objective = float(info.objective_function_value)
        return Eq4Result(
            status=status, objective=objective,
            bound=float(info.mip_dual_bound) if is_mip else objective,
            gap=float(info.mip_gap) if is_mip else 0.0,
            nodes=int(info.mip_node_count) if is_mip else 0,
            lp_iterations=int(getattr(info, "simplex_iteration_count", 0)) + int(
                getattr(info, "ipm_iteration_count", 0)),
            z=z, compile_time=compile_time, solve_time=solve_time)


_MODELS: OrderedDict[Shape, Eq4] = OrderedDict()
_MODELS_LOCK = threading.Lock()


def model(shape: Shape) -> Eq4:
    """The cached :class:`Eq4` of ``shape`` (built on first use; least recently used evicted)."""
    with _MODELS_LOCK:
        found = _MODELS.get(shape)
        if found is not None:
            _MODELS.move_to_end(shape)
            return found
    built = Eq4(shape)  # outside the lock: building takes a while, others may use the cache
    with _MODELS_LOCK:
        found = _MODELS.setdefault(shape, built)
        _MODELS.move_to_end(shape)
        while len(_MODELS) > CACHE_SIZE:
            _MODELS.popitem(last=False)
    return found


def clear_cache() -> None:
    """Forget every compiled shape (benchmarks of the first solve use it)."""
    with _MODELS_LOCK:
        _MODELS.clear()
