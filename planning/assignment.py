"""Task assignment: the MILP of paper eq. 4a–4e with subtour elimination and a balanced makespan.

Graph (paper §4.2, Fig. 3). For each drone d the vertices are its source o_d (where it is at t₀),
its sink h_d (its home; the same point as o_d for a fresh mission) and the tasks it can serve
(``Vehicle.can_serve(task.requires)``). A target is a node at its box centre; a blade is ONE node
(its four extreme points, two per side: one drone sweeps every side, §4.2). Edge e_ij|d carries
the synchronised rest-to-rest flight time w_ij|d of :mod:`planning.primitives`; a blade node is
entered at a side's leading edge and left from a side's leading edge (the shorter of the sides;
the order of sides is fixed afterwards with the true times).

Variables: z_ij|d ∈ {0, 1} (edge used), f_ij|d >= 0 (single-commodity flow), x_j|d = Σ_i z_ij|d
(drone d serves task j), R_d (route time of d), M (makespan).

    minimise   M + γ Σ_d R_d                                                   (4a, balanced)
    s.t.       Σ_i z_ij|d = Σ_i z_ji|d = x_j|d <= 1         ∀ j ∈ T, d        (4b)
               Σ_d x_j|d >= 1                               ∀ j ∈ T           (4c)
               Σ_j z_{o_d j}|d = 1,  Σ_j z_{j h_d}|d = 1    ∀ d               (4d, 4e)
               R_d = Σ w_ij|d z_ij|d + Σ_j s_j|d x_j|d <= M  ∀ d               (makespan)
               M >= max_j min_d (w_{o_d j} + s_j|d + w_{j h_d})               (valid bound)
               Σ_j f_{o_d j}|d = Σ_j x_j|d,  Σ_i f_ij|d − Σ_k f_jk|d = x_j|d,
               z_ij|d <= f_ij|d <= (τ_d − [i ∈ T]) z_ij|d  (j ∈ T),  f_{i h_d} = 0   (no subtours)

s_j|d is the service time: the dwell T_ins of a target, or for a blade the sweeps
max(T_bla, flight time leading edge → rotor shaft) of every side plus the transfers between the
sides. The flow constraints make every drone's route ONE tour from o_d through its tasks to h_d
(the paper joins subtours afterwards; here they cannot occur, and a solution with a cycle would
raise :class:`AssignmentError` rather than be flown). The edge o_d → h_d lets a drone without
useful work stay home (the paper's "= 1" would force it to leave). z binary instead of the
paper's integer is no loss: the graph is complete and flight times obey the triangle inequality,
so passing a node twice never pays. γ (default 0.1) makes the makespan dominate and the total
flight time break ties, so the fleet's mission time is balanced as the paper intends.

Speed and determinism: min-max objectives have weak LP bounds, so HiGHS alone needs seconds. A
greedy insertion + local search (relocate, swap, or-opt, 2-opt) gives a MIP start, handed to
HiGHS (called directly through highspy: cvxpy's import alone took 0.8 s) with
``setSolution``; HiGHS then improves / certifies it until the relative gap target or the node
limit of :class:`MilpLimits` — limits HiGHS counts itself, single-threaded with a fixed seed,
so the answer is the same on a loaded machine. The wall-clock ``time_limit`` is a last resort
that says so in :attr:`Assignment.status` (``time_limit``) and its warnings. Models with more
edge binaries than ``max_binaries`` (where HiGHS' root node alone takes seconds) keep the
local-search tours and report their gap to the LP relaxation (status ``heuristic``).
Status, objective, bound, gap and work: :meth:`Assignment.report`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import chain
from typing import Any

import numpy as np

from planning.mission import Blade, Mission, Target, Vehicle
from planning.primitives import flight_time
from planning.trajectory import TaskVisit

log = logging.getLogger(__name__)


class AssignmentError(RuntimeError):
    """The MILP has no solution (e.g. a task no drone may serve) or the solver failed."""


@dataclass(frozen=True)
class TaskNode:
    """A MILP vertex in T: a target box or a whole blade."""

    id: str
    kind: str  # "target" | "blade"
    task: Target | Blade

    @property
    def requires(self) -> tuple[str, ...]:
        return self.task.requires

    def entry_points(self) -> list[np.ndarray]:
        if isinstance(self.task, Target):
            return [self.task.center]
        return [np.asarray(s.leading_edge, dtype=float) for s in self.task.sides]


def sweep_time(blade: Blade, side_index: int, vehicle: Vehicle) -> float:
    """Duration of one side's sweep leading edge → rotor shaft: max(T_bla, fastest transfer)."""
    side = blade.sides[side_index]
    return max(blade.sweep_time, flight_time(side.leading_edge, side.rotor_shaft, vehicle.limits))


def blade_side_order(blade: Blade, first: int) -> list[tuple[int, bool]]:
    """Order of the sides starting at side ``first``: (index, from leading edge?) alternating.

    Side ``first`` is swept leading edge → rotor shaft, the next rotor shaft → leading edge
    (the drone passes around the rotor shaft), and so on.
    """
    n = len(blade.sides)
    order = [first] + [i for i in range(n) if i != first]
    return [(idx, k % 2 == 0) for k, idx in enumerate(order)]


def blade_points(blade: Blade, first: int) -> tuple[np.ndarray, np.ndarray]:
    """(entry, exit) points of a blade visit that starts on side ``first``."""
    order = blade_side_order(blade, first)
    idx0, _ = order[0]
    idx_last, forward_last = order[-1]
    side_last = blade.sides[idx_last]
    exit_point = side_last.rotor_shaft if forward_last else side_last.leading_edge
    return (np.asarray(blade.sides[idx0].leading_edge, float), np.asarray(exit_point, float))


def blade_service_time(blade: Blade, vehicle: Vehicle, first: int = 0) -> float:
    """Σ sweeps + Σ transfers between consecutive sides (rotor shaft ↔ rotor shaft, ...)."""
    total = 0.0
    order = blade_side_order(blade, first)
    prev_end: np.ndarray | None = None
    for idx, forward in order:
        side = blade.sides[idx]
        a, b = (side.leading_edge, side.rotor_shaft) if forward else (
            side.rotor_shaft, side.leading_edge)
        if prev_end is not None:
            total += flight_time(prev_end, a, vehicle.limits)
        total += sweep_time(blade, idx, vehicle)
        prev_end = np.asarray(b, float)
    return total


def service_time(node: TaskNode, vehicle: Vehicle) -> float:
    """s_j|d: dwell T_ins of a target, the whole sweep of a blade."""
    if isinstance(node.task, Target):
        return node.task.dwell
    return min(blade_service_time(node.task, vehicle, first)
               for first in range(len(node.task.sides)))


@dataclass
class Assignment:
    """MILP result: each drone's ordered visits with timing, and solver figures."""

    routes: dict[str, list[TaskVisit]]
    return_times: dict[str, float]  # arrival back home (s, mission clock)
    objective: float
    makespan: float
    total_time: float
    solve_time: float  # HiGHS, s
    build_time: float  # graph + weights + model + MIP start, s
    status: str
    warnings: list[str] = field(default_factory=list)
    rounds: int = 1  # HiGHS solves
    mip_gap: float = float("nan")  # HiGHS' final relative gap (<= mip_rel_gap when optimal)
    heuristic_objective: float = float("nan")  # objective of the MIP start
    bound: float = float("nan")  # HiGHS' dual bound on the objective
    nodes: int = 0  # branch-and-bound nodes explored
    lp_iterations: int = 0  # simplex iterations
    limits: MilpLimits | None = None

    def report(self) -> dict[str, object]:
        """Status, objective, bound, gap and work of the solve (for the plan file / CLI)."""
        return {"status": self.status, "objective": self.objective, "bound": self.bound,
                "gap": self.mip_gap, "nodes": self.nodes, "solve_time": self.solve_time,
                "build_time": self.build_time, "heuristic_objective": self.heuristic_objective,
                "makespan": self.makespan, "total_time": self.total_time,
                "gap_target": self.limits.mip_rel_gap if self.limits else None,
                "node_limit": self.limits.max_nodes if self.limits else None,
                "max_binaries": self.limits.max_binaries if self.limits else None,
                "lp_iterations": self.lp_iterations,
                "time_limit": self.limits.time_limit if self.limits else None}

    def task_order(self) -> dict[str, list[str]]:
        """Vehicle id → ordered task ids (a blade once, although it has a visit per side)."""
        out: dict[str, list[str]] = {}
        for vid, visits in self.routes.items():
            ids: list[str] = []
            for visit in visits:
                if not ids or ids[-1] != visit.task_id:
                    ids.append(visit.task_id)
            out[vid] = ids
        return out

    def owner(self) -> dict[str, str]:
        """Task id → the vehicle that serves it."""
        return {tid: vid for vid, ids in self.task_order().items() for tid in ids}


def task_nodes(mission: Mission, task_ids: Sequence[str] | None = None) -> list[TaskNode]:
    nodes = [TaskNode(t.id, "target", t) for t in mission.targets]
    nodes += [TaskNode(b.id, "blade", b) for b in mission.blades]
    if task_ids is not None:
        wanted = set(task_ids)
        unknown = wanted - {n.id for n in nodes}
        if unknown:
            raise AssignmentError(f"unknown task ids {sorted(unknown)}")
        nodes = [n for n in nodes if n.id in wanted]
    return nodes


def _edge_time(vehicle: Vehicle, a: TaskNode | np.ndarray, b: TaskNode | np.ndarray) -> float:
    """w_ij|d between a point or the exit of a node and a point or the entry of a node."""
    starts = [a] if isinstance(a, np.ndarray) else a.entry_points()
    ends = [b] if isinstance(b, np.ndarray) else b.entry_points()
    return min(flight_time(p, q, vehicle.limits) for p in starts for q in ends)


@dataclass(frozen=True)
class MilpLimits:
    """When HiGHS stops (eq. 4). The answer must not depend on the machine's load, so the
    limits are a relative gap target and a work limit (branch-and-bound nodes), both counted
    by HiGHS itself (single thread, fixed seed: the same model gives the same incumbent on
    any machine); the wall-clock ``time_limit`` is only a last resort, and an assignment it
    cuts short says so loudly (:attr:`Assignment.status` ``time_limit``, a warning).

    HiGHS has no work limit for its root node (cut separation), which takes seconds beyond a
    few hundred edge binaries on 2 cores (measured: 202 binaries 0.03 s, 732 binaries 1.3–2.3 s
    for the root alone, 4 000 binaries > 30 s). Models with more than ``max_binaries`` edges
    therefore keep the local-search incumbent (status ``heuristic``) and report its gap to the
    LP relaxation's bound — deterministic too."""

    mip_rel_gap: float = 0.10  # (incumbent − bound) / incumbent at which the MILP is done
    max_nodes: int = 1000  # branch-and-bound nodes (deterministic work limit)
    max_binaries: int = 400  # larger models: the local-search incumbent and the LP bound
    time_limit: float = 30.0  # s, last resort only


def _highs() -> Any:
    """A silent HiGHS instance (``output_flag`` off before its first method call, so the
    banner is not printed: ERGO-Code/HiGHS#1702)."""
    try:
        from highspy.highs import _Highs  # the bare solver, without highspy's callbacks
    except ImportError:  # pragma: no cover - older highspy
        from highspy import Highs as _Highs
    h = _Highs()
    h.setOptionValue("output_flag", False)
    return h


def assign_tasks(
    mission: Mission,
    vehicle_ids: Sequence[str] | None = None,
    task_ids: Sequence[str] | None = None,
    origins: Mapping[str, Sequence[float]] | None = None,
    t_start: float = 0.0,
    total_weight: float = 0.1,
    limits: MilpLimits | None = None,
    time_limit: float | None = None,
    mip_rel_gap: float | None = None,
    verbose: bool = False,
) -> Assignment:
    """Solve the MILP (eq. 4, balanced, subtour-free) for ``vehicle_ids`` and ``task_ids``.

    ``origins`` gives each drone's position at ``t_start`` (default: its mission ``start``); the
    route ends at the mission ``start`` (home). Defaults plan every drone and every task.
    ``limits`` (or the ``time_limit`` / ``mip_rel_gap`` shorthands) say when HiGHS stops;
    ``verbose`` shows HiGHS' log (otherwise HiGHS is silent, banner included).
    Raises :class:`AssignmentError` if a task has no capable drone or HiGHS finds no solution.
    """
    import highspy
    import scipy.sparse as sp

    lim = limits or MilpLimits()
    if time_limit is not None or mip_rel_gap is not None:
        lim = replace(lim, mip_rel_gap=lim.mip_rel_gap if mip_rel_gap is None else mip_rel_gap,
                      time_limit=lim.time_limit if time_limit is None else time_limit)
    t0 = time.perf_counter()
    vehicles = [mission.vehicle(v) for v in (vehicle_ids or mission.vehicle_ids)]
    nodes = task_nodes(mission, task_ids)
    origins = dict(origins or {})
    for node in nodes:
        if not any(v.can_serve(node.requires) for v in vehicles):
            raise AssignmentError(
                f"task {node.id!r} requires {list(node.requires)} and no drone of "
                f"{[v.id for v in vehicles]} has it")

    # per drone: local vertices [source, sink, tasks...], full weight matrix W_d and edges
    edges: list[tuple[int, int, int]] = []  # (drone index, from local, to local)
    weights: list[float] = []
    local_tasks: list[list[int]] = []  # drone -> global task index of local vertex 2..
    service: list[dict[int, float]] = []
    matrices: list[np.ndarray] = []
    for d, veh in enumerate(vehicles):
        src = np.asarray(origins.get(veh.id, veh.start), dtype=float)
        home = np.asarray(veh.start, dtype=float)
        mine = [q for q, node in enumerate(nodes) if veh.can_serve(node.requires)]
        local_tasks.append(mine)
        service.append({q: service_time(nodes[q], veh) for q in mine})
        verts: list[TaskNode | np.ndarray] = [src, home] + [nodes[q] for q in mine]
        mat = np.zeros((len(verts), len(verts)))
        for i, a in enumerate(verts):
            for k, b in enumerate(verts):
                if i == k or i == 1 or k == 0:  # nothing leaves the sink or enters the source
                    continue
                mat[i, k] = _edge_time(veh, a, b)
                edges.append((d, i, k))
                weights.append(mat[i, k])
        matrices.append(mat)
    n_edges = len(edges)
    n_tasks = len(nodes)
    n_drones = len(vehicles)
    w = np.asarray(weights)
    index = {edge: e for e, edge in enumerate(edges)}
    x_index: dict[tuple[int, int], int] = {}  # x_j|d: (d, q) pairs
    for d, mine in enumerate(local_tasks):
        for q in mine:
            x_index[(d, q)] = len(x_index)
    n_x = len(x_index)

    def glob(d: int, local: int) -> int:
        return local_tasks[d][local - 2]

    def incidence(select: Callable[[tuple[int, int, int]], int | None], n_rows: int) -> Any:
        r, c = [], []
        for e, edge in enumerate(edges):
            key = select(edge)
            if key is not None:
                r.append(key)
                c.append(e)
        return sp.csr_matrix((np.ones(len(r)), (r, c)), shape=(n_rows, n_edges))

    a_in = incidence(lambda e: x_index[(e[0], glob(e[0], e[2]))] if e[2] >= 2 else None, n_x)
    a_out = incidence(lambda e: x_index[(e[0], glob(e[0], e[1]))] if e[1] >= 2 else None, n_x)
    a_src = incidence(lambda e: e[0] if e[1] == 0 else None, n_drones)
    a_snk = incidence(lambda e: e[0] if e[2] == 1 else None, n_drones)
    a_route = sp.csr_matrix((w, ([e[0] for e in edges], range(n_edges))),
                            shape=(n_drones, n_edges))
    x_drone = sp.csr_matrix((np.ones(n_x), ([d for d, _ in x_index], range(n_x))),
                            shape=(n_drones, n_x))
    x_task = sp.csr_matrix((np.ones(n_x), ([q for _, q in x_index], range(n_x))),
                           shape=(n_tasks, n_x))
    s_vec = np.asarray([service[d][q] for d, q in x_index])
    # flow on i → j: at most the tasks of d not yet served (τ_d, or τ_d − 1 after a task), at
    # least 1 if j is a task; none into the sink. These bounds tighten the LP relaxation.
    cap = np.asarray([0.0 if e[2] == 1 else len(local_tasks[e[0]]) - (1 if e[1] >= 2 else 0)
                      for e in edges], dtype=float)
    floor = np.asarray([1.0 if e[2] >= 2 else 0.0 for e in edges])
    # constant lower bound on the makespan: every task costs its cheapest capable drone at
    # least a round trip origin → task → home plus its service (tightens the weak LP bound)
    round_trip = [
        min(matrices[d][0, 2 + local_tasks[d].index(q)] + service[d][q]
            + matrices[d][2 + local_tasks[d].index(q), 1]
            for d in range(n_drones) if q in service[d])
        for q in range(n_tasks)
    ]

    # columns [z (n_edges, binary), f (n_edges), x (n_x), M]; rows as in the module docstring
    zero_ex, zero_ee, zero_xx = (sp.csr_matrix((n_x, n_edges)), sp.csr_matrix((n_edges, n_edges)),
                                 sp.csr_matrix((n_x, n_x)))
    eye_e, eye_x = sp.identity(n_edges, format="csr"), sp.identity(n_x, format="csr")
    col_d = sp.csr_matrix(np.ones((n_drones, 1)))
    blocks = [
        # rows                     z                  f           x                          M
        (a_in, zero_ex, -eye_x, None, 0.0, 0.0),                                     # (4b) in
        (a_out, zero_ex, -eye_x, None, 0.0, 0.0),                                    # (4b) out
        (sp.csr_matrix((n_tasks, n_edges)), sp.csr_matrix((n_tasks, n_edges)), x_task, None,
         1.0, np.inf),                                                               # (4c)
        (a_src, sp.csr_matrix((n_drones, n_edges)), sp.csr_matrix((n_drones, n_x)), None,
         1.0, 1.0),                                                                  # (4d)
        (a_snk, sp.csr_matrix((n_drones, n_edges)), sp.csr_matrix((n_drones, n_x)), None,
         1.0, 1.0),                                                                  # (4e)
        (a_route, sp.csr_matrix((n_drones, n_edges)), x_drone @ sp.diags(s_vec), -col_d,
         -np.inf, 0.0),                                                              # R_d <= M
        (sp.csr_matrix((n_drones, n_edges)), a_src, -x_drone, None, 0.0, 0.0),       # flow out
        (sp.csr_matrix((n_x, n_edges)), a_in - a_out, -eye_x, None, 0.0, 0.0),       # flow kept
        (-sp.diags(cap), eye_e, sp.csr_matrix((n_edges, n_x)), None, -np.inf, 0.0),  # f <= cap z
        (sp.diags(floor), -eye_e, sp.csr_matrix((n_edges, n_x)), None, -np.inf, 0.0),  # f >= z
    ]
    del zero_ee, zero_xx
    rows, lo, hi = [], [], []
    for bz, bf, bx, bm, rlo, rhi in blocks:
        n_r = bz.shape[0]
        rows.append(sp.hstack([bz, bf, bx, bm if bm is not None else sp.csr_matrix((n_r, 1))]))
        lo.append(np.full(n_r, rlo))
        hi.append(np.full(n_r, rhi))
    a_mat = sp.vstack(rows).tocsc()
    n_col = 2 * n_edges + n_x + 1
    inf = highspy.kHighsInf
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n_col, a_mat.shape[0]
    # minimise M + γ Σ_d R_d, R_d = Σ w z + Σ s x
    lp.col_cost_ = np.concatenate([total_weight * w, np.zeros(n_edges), total_weight * s_vec,
                                   [1.0]])
    lp.col_lower_ = np.concatenate([np.zeros(2 * n_edges + n_x), [max(round_trip, default=0.0)]])
    lp.col_upper_ = np.concatenate([np.ones(n_edges), np.full(n_edges, inf), np.ones(n_x),
                                    [inf]])
    lp.row_lower_ = np.maximum(np.concatenate(lo), -inf)
    lp.row_upper_ = np.minimum(np.concatenate(hi), inf)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = a_mat.indptr.astype(np.int32)
    lp.a_matrix_.index_ = a_mat.indices.astype(np.int32)
    lp.a_matrix_.value_ = a_mat.data
    lp.integrality_ = ([highspy.HighsVarType.kInteger] * n_edges
                       + [highspy.HighsVarType.kContinuous] * (n_edges + n_x + 1))

    # MIP start: greedy insertion + local search (a feasible, usually near-optimal tour)
    heuristic = _heuristic_routes(matrices, [[service[d][q] for q in local_tasks[d]]
                                             for d in range(n_drones)], local_tasks,
                                  n_tasks, total_weight)
    start = np.zeros(n_col)
    for d, tour in enumerate(heuristic):
        remaining = len(tour)
        for i, k in zip([0] + tour, tour + [1], strict=True):
            e = index[(d, i, k)]
            start[e] = 1.0
            start[n_edges + e] = remaining
            if k >= 2:
                start[2 * n_edges + x_index[(d, glob(d, k))]] = 1.0
                remaining -= 1
    routes_start = a_route @ start[:n_edges] + x_drone @ (s_vec * start[2 * n_edges:-1])
    start[-1] = max(float(routes_start.max(initial=0.0)), max(round_trip, default=0.0))
    heuristic_value = float(lp.col_cost_ @ start)
    t_build = time.perf_counter() - t0

    h = _highs()
    if verbose:
        h.setOptionValue("output_flag", True)
    for name, value in (("mip_rel_gap", float(lim.mip_rel_gap)),
                        ("mip_max_nodes", int(lim.max_nodes)),
                        ("time_limit", float(lim.time_limit)),
                        ("threads", 1), ("random_seed", 0),
                        ("mip_heuristic_effort", 0.0),
                        # the sub-MIP heuristics mostly re-find the MIP start here
                        ("mip_heuristic_run_rins", False), ("mip_heuristic_run_rens", False),
                        ("mip_heuristic_run_root_reduced_cost", False),
                        ("mip_heuristic_run_feasibility_jump", False)):
        h.setOptionValue(name, value)
    t1 = time.perf_counter()
    if n_edges > lim.max_binaries:
        return _heuristic_assignment(
            mission, h, lp, start, heuristic, heuristic_value, vehicles, nodes, local_tasks,
            origins, t_start, lim, t_build, t1)
    h.passModel(lp)
    sol = highspy.HighsSolution()
    sol.col_value = start
    sol.value_valid = True
    h.setSolution(sol)
    h.run()
    t_solve = time.perf_counter() - t1
    model_status = h.getModelStatus()
    info = h.getInfo()
    status = {
        highspy.HighsModelStatus.kOptimal: "optimal",
        highspy.HighsModelStatus.kSolutionLimit: "node_limit",
        highspy.HighsModelStatus.kTimeLimit: "time_limit",
        highspy.HighsModelStatus.kInfeasible: "infeasible",
        highspy.HighsModelStatus.kIterationLimit: "iteration_limit",
    }.get(model_status, h.modelStatusToString(model_status).lower().replace(" ", "_"))
    solution = h.getSolution()
    gap = float(info.mip_gap)
    bound = float(info.mip_dual_bound)
    objective = float(info.objective_function_value)
    if solution.value_valid and info.primal_solution_status != 0:
        zv = np.round(np.asarray(solution.col_value)[:n_edges]).astype(int)
    elif status in ("infeasible",):
        raise AssignmentError(f"assignment MILP is {status}")
    else:  # stopped before HiGHS took the MIP start on: the start is a feasible assignment
        zv = np.round(start[:n_edges]).astype(int)
        objective, gap = heuristic_value, float("nan")
    nodes_explored = int(info.mip_node_count)
    tours, cycles = _extract_tours(edges, zv, n_drones)
    if cycles:  # cannot happen with the flow constraints; say so rather than fly a subtour
        raise AssignmentError(
            f"subtour elimination failed: cycles {[[glob(d, i) for i in c] for d, c in cycles]}")

    warnings: list[str] = []
    if status == "time_limit":
        warnings.append(f"MILP stopped at its {lim.time_limit:g} s wall-clock limit (gap "
                        f"{gap:.1%}): this assignment depends on the machine's speed")
        log.warning("assignment MILP hit the %g s wall-clock limit (gap %.1f%%): the result "
                    "depends on the machine's load", lim.time_limit, 100 * gap)
    orders = [[glob(d, i) for i in tours[d]] for d in range(n_drones)]
    return _make_assignment(mission, vehicles, nodes, orders, origins, t_start, objective, bound,
                            gap, status, nodes_explored, lim, heuristic_value, t_build, t_solve,
                            warnings, int(getattr(info, "simplex_iteration_count", 0)))


def _make_assignment(
    mission: Mission, vehicles: Sequence[Vehicle], nodes: Sequence[TaskNode],
    orders: Sequence[Sequence[int]], origins: Mapping[str, Sequence[float]], t_start: float,
    objective: float, bound: float, gap: float, status: str, nodes_explored: int,
    lim: MilpLimits, heuristic_value: float, t_build: float, t_solve: float,
    warnings: list[str], lp_iterations: int,
) -> Assignment:
    """Timed routes of the chosen tours and the solver's figures."""
    routes: dict[str, list[TaskVisit]] = {}
    returns: dict[str, float] = {}
    for d, veh in enumerate(vehicles):
        src = np.asarray(origins.get(veh.id, veh.start), dtype=float)
        visits, back = time_route(veh, [nodes[q] for q in orders[d]], src, t_start)
        routes[veh.id] = visits
        returns[veh.id] = back
    for node in nodes:
        if not any(v.task_id == node.id for vs in routes.values() for v in vs):
            raise AssignmentError(f"task {node.id!r} not assigned")
    horizon = mission.horizon - mission.timing.home_hold
    for vid, back in returns.items():
        if back > horizon + 1e-9:
            warnings.append(f"{vid}: route ends at {back:.2f} s, after T_N − T_hm = "
                            f"{horizon:.2f} s at nominal limits")
    makespan_val = max(returns.values()) - t_start if returns else 0.0
    total_val = sum(b - t_start for b in returns.values())
    log.info("MILP %s: makespan %.2f s, total %.2f s, gap %.2g, %d nodes, build %.3f s, "
             "solve %.3f s", status, makespan_val, total_val, gap, nodes_explored, t_build,
             t_solve)
    return Assignment(
        routes=routes, return_times=returns, objective=objective,
        makespan=makespan_val, total_time=total_val, solve_time=t_solve, build_time=t_build,
        status=status, warnings=warnings, rounds=1, mip_gap=gap,
        heuristic_objective=heuristic_value, bound=bound, nodes=nodes_explored,
        lp_iterations=lp_iterations, limits=lim,
    )


def _heuristic_assignment(
    mission: Mission, h: Any, lp: Any, start: np.ndarray, heuristic: Sequence[Sequence[int]],
    heuristic_value: float, vehicles: Sequence[Vehicle], nodes: Sequence[TaskNode],
    local_tasks: Sequence[Sequence[int]], origins: Mapping[str, Sequence[float]],
    t_start: float, lim: MilpLimits, t_build: float, t1: float,
) -> Assignment:
    """A model too large for HiGHS' root node: the local-search tours, certified by the bound
    of the LP relaxation (``status`` ``heuristic``, gap to that bound)."""
    import highspy

    lp.integrality_ = [highspy.HighsVarType.kContinuous] * lp.num_col_
    h.setOptionValue("solver", "ipm")  # measured 3–4x faster than simplex on this LP
    h.setOptionValue("run_crossover", "off")  # the bound is all that is needed
    h.passModel(lp)
    h.run()
    info = h.getInfo()
    bound = float(info.objective_function_value) if h.getModelStatus() == \
        highspy.HighsModelStatus.kOptimal else float("nan")
    gap = (heuristic_value - bound) / heuristic_value if heuristic_value > 0 and \
        np.isfinite(bound) else float("nan")
    orders = [[local_tasks[d][i - 2] for i in heuristic[d]] for d in range(len(vehicles))]
    log.info("assignment model has %d edge binaries (> %d): local-search tours, gap %.1f%% to "
             "the LP bound", int(sum(1 for t in lp.integrality_)), lim.max_binaries,
             100 * gap if np.isfinite(gap) else float("nan"))
    return _make_assignment(mission, vehicles, nodes, orders, origins, t_start, heuristic_value,
                            bound, gap, "heuristic", 0, lim, heuristic_value, t_build,
                            time.perf_counter() - t1, [],
                            int(getattr(info, "simplex_iteration_count", 0)))


def _extract_tours(
    edges: Sequence[tuple[int, int, int]], used: np.ndarray, n_drones: int
) -> tuple[dict[int, list[int]], list[tuple[int, list[int]]]]:
    """Per drone the tour source → ... → sink (local task vertices), and the cycles apart."""
    tours: dict[int, list[int]] = {}
    cycles: list[tuple[int, list[int]]] = []
    for d in range(n_drones):
        succ = {i: k for (dd, i, k), u in zip(edges, used, strict=True) if u and dd == d}
        tour: list[int] = []
        cur = succ.get(0, 1)
        while cur != 1:
            tour.append(cur)
            cur = succ[cur]
        tours[d] = tour
        left = set(succ) - {0} - set(tour)
        while left:
            first = min(left)
            cyc = [first]
            cur = succ[first]
            while cur != first:
                cyc.append(cur)
                cur = succ[cur]
            cycles.append((d, cyc))
            left -= set(cyc)
    return tours, cycles


def time_route(
    vehicle: Vehicle, route: Sequence[TaskNode], origin: np.ndarray, t_start: float = 0.0
) -> tuple[list[TaskVisit], float]:
    """Timed visits along a route at nominal limits; returns (visits, time back home).

    A blade's side order is the one that makes (previous → entry) + service + (exit → next)
    shortest. A visit's arrival is the end of the flight to it, its [start, end] the dwell or
    the side's sweep.
    """
    visits: list[TaskVisit] = []
    pos = np.asarray(origin, dtype=float)
    t = t_start
    home = np.asarray(vehicle.start, dtype=float)
    for k, node in enumerate(route):
        nxt = route[k + 1].entry_points()[0] if k + 1 < len(route) else home
        if isinstance(node.task, Target):
            t += flight_time(pos, node.task.center, vehicle.limits)
            visits.append(TaskVisit(node.id, "target", arrival=t, start=t,
                                    end=t + node.task.dwell))
            t += node.task.dwell
            pos = node.task.center
            continue
        blade = node.task
        best_first, best_cost = 0, float("inf")
        for first in range(len(blade.sides)):
            entry, exit_point = blade_points(blade, first)
            cost = (flight_time(pos, entry, vehicle.limits)
                    + blade_service_time(blade, vehicle, first)
                    + flight_time(exit_point, nxt, vehicle.limits))
            if cost < best_cost:
                best_first, best_cost = first, cost
        for idx, forward in blade_side_order(blade, best_first):
            side = blade.sides[idx]
            a, b = (side.leading_edge, side.rotor_shaft) if forward else (
                side.rotor_shaft, side.leading_edge)
            t += flight_time(pos, a, vehicle.limits)
            arrival = t
            t += sweep_time(blade, idx, vehicle)
            visits.append(TaskVisit(node.id, "blade", arrival=arrival, start=arrival, end=t,
                                    side_id=side.id))
            pos = np.asarray(b, dtype=float)
    t += flight_time(pos, home, vehicle.limits)
    return visits, t


def _route_cost(mat: np.ndarray, tour: Sequence[int], service: Sequence[float]) -> float:
    """R_d of a tour of local task vertices (>= 2) from source 0 to sink 1."""
    if not tour:
        return float(mat[0, 1])
    total = mat[0, tour[0]] + mat[tour[-1], 1]
    total += sum(mat[a, b] for a, b in zip(tour[:-1], tour[1:], strict=True))
    return float(total + sum(service[i - 2] for i in tour))


def _heuristic_routes(
    matrices: Sequence[np.ndarray],
    services: Sequence[Sequence[float]],
    local_tasks: Sequence[Sequence[int]],
    n_tasks: int,
    total_weight: float,
) -> list[list[int]]:
    """A MIP start: greedy regret insertion of the tasks (fewest capable drones first), then
    local search while J = max_d R_d + γ Σ_d R_d decreases: relocate a task (any drone, any
    place), swap two tasks of different drones, move a segment of 2–3 tasks within a tour
    (or-opt) and 2-opt. Deterministic; tours in local vertex indices."""
    n_drones = len(matrices)
    local_of = [{q: 2 + i for i, q in enumerate(tasks)} for tasks in local_tasks]
    tours: list[list[int]] = [[] for _ in range(n_drones)]
    costs = [_route_cost(matrices[d], [], services[d]) for d in range(n_drones)]

    def total(cs: Sequence[float]) -> float:
        return max(cs) + total_weight * sum(cs)

    def cost(d: int, tour: Sequence[int]) -> float:
        return _route_cost(matrices[d], tour, services[d])

    order = sorted(range(n_tasks), key=lambda q: (sum(q in lo for lo in local_of), q))
    for q in order:
        best: tuple[float, int, int, float] | None = None
        for d in range(n_drones):
            if q not in local_of[d]:
                continue
            for pos in range(len(tours[d]) + 1):
                trial = tours[d][:pos] + [local_of[d][q]] + tours[d][pos:]
                c = cost(d, trial)
                value = total([c if e == d else costs[e] for e in range(n_drones)])
                if best is None or value < best[0] - 1e-12:
                    best = (value, d, pos, c)
        assert best is not None
        _, d, pos, c = best
        tours[d].insert(pos, local_of[d][q])
        costs[d] = c
    current = total(costs)

    def try_pair(d: int, td: list[int], e: int, te: list[int]) -> bool:
        nonlocal current
        cd = cost(d, td)
        ce = cost(e, te) if e != d else cd
        new = [cd if k == d else ce if k == e else costs[k] for k in range(n_drones)]
        value = total(new)
        if value < current - 1e-9:
            tours[d], costs[d] = td, cd
            if e != d:
                tours[e], costs[e] = te, ce
            current = value
            return True
        return False

    def task_of(d: int, vertex: int) -> int:
        return local_tasks[d][vertex - 2]

    Move = tuple[int, list[int], int, list[int]]  # (d, new tour of d, e, new tour of e)

    def relocations() -> Iterator[Move]:
        """One task anywhere (the drone of the longest route first)."""
        for d in sorted(range(n_drones), key=lambda k: -costs[k]):
            for i in range(len(tours[d])):
                q = task_of(d, tours[d][i])
                rest = tours[d][:i] + tours[d][i + 1:]
                for e in range(n_drones):
                    if q not in local_of[e]:
                        continue
                    base = rest if e == d else tours[e]
                    for pos in range(len(base) + 1):
                        if e == d and pos == i:
                            continue
                        te = base[:pos] + [local_of[e][q]] + base[pos:]
                        yield d, te if e == d else rest, e, te

    def swaps() -> Iterator[Move]:
        """A task of d with a task of e, each into the other's place."""
        for d in range(n_drones):
            for e in range(d + 1, n_drones):
                for i in range(len(tours[d])):
                    qi = task_of(d, tours[d][i])
                    if qi not in local_of[e]:
                        continue
                    for j in range(len(tours[e])):
                        qj = task_of(e, tours[e][j])
                        if qj in local_of[d]:
                            yield (d, tours[d][:i] + [local_of[d][qj]] + tours[d][i + 1:],
                                   e, tours[e][:j] + [local_of[e][qi]] + tours[e][j + 1:])

    def reorders() -> Iterator[Move]:
        """Or-opt (segments of 2–3 moved within the tour, either way round), then 2-opt."""
        for d in range(n_drones):
            tour = tours[d]
            n = len(tour)
            for length in (2, 3):
                for i in range(n - length + 1):
                    seg, rest = tour[i:i + length], tour[:i] + tour[i + length:]
                    for pos in range(len(rest) + 1):
                        if pos != i:
                            for piece in (seg, seg[::-1]):
                                yield d, rest[:pos] + piece + rest[pos:], d, []
            for i in range(n - 1):
                for k in range(i + 1, n):
                    yield d, tour[:i] + tour[i:k + 1][::-1] + tour[k + 1:], d, []

    # first improvement; after every accepted move the neighbourhoods restart from relocations
    while any(try_pair(*move) for move in chain(relocations(), swaps(), reorders())):
        pass
    return tours
