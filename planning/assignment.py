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

The model is written in cvxpy as the paper writes it (:mod:`planning.assignment_milp`: one
named constraint per equation) and solved by HiGHS through cvxpy's HIGHS interface; its compiled
form is cached per shape (which drone may serve which task), the weights being cvxpy
Parameters, so reassigning tasks in flight does not pay cvxpy's compilation again.

Speed and determinism: min-max objectives have weak LP bounds, so HiGHS alone needs seconds. A
greedy insertion + local search (relocate, swap, or-opt, 2-opt;
:mod:`planning.assignment_search`) gives a MIP start, handed to HiGHS through cvxpy's warm
start; HiGHS then improves / certifies it until the relative gap target or the node limit of
:class:`MilpLimits` — limits HiGHS counts itself, single-threaded with a fixed seed, so the
answer is the same on a loaded machine. The wall-clock ``time_limit`` is a last resort that
says so in :attr:`Assignment.status` (``time_limit``) and its warnings. Models with more edge
binaries than ``max_binaries`` (where HiGHS' root node alone takes seconds) keep the
local-search tours and report their gap to the LP relaxation (status ``heuristic``).
Status, objective, bound, gap and work: :meth:`Assignment.report`.

Makespan and horizon: w_ij|d are rest-to-rest flight times between box centres at the
*nominal* limits, so the makespan (the latest return home, from ``t_start``) is the time of the
routes flown stopping at every centre — e.g. 18.4 s on the paper scenario, whose horizon T_N is
13 s. That is not the plan's duration: the warm start of eq. 5 time-scales each route into
T_N − T_hm, and the trajectory optimiser then only enters each box (not its centre) and does not
stop between tasks, within the limits. :meth:`Assignment.report` gives the window and the time
scale (makespan / window); a route longer than the window also gives a warning.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planning.assignment_milp import Eq4Data, Eq4Result, Shape, model
from planning.assignment_search import local_search_routes, route_cost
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
    solve_time: float  # HiGHS through cvxpy, s
    build_time: float  # graph + weights + MIP start + cvxpy model (compile_time), s
    status: str
    warnings: list[str] = field(default_factory=list)
    rounds: int = 1  # HiGHS solves
    mip_gap: float = float("nan")  # HiGHS' final relative gap (<= mip_rel_gap when optimal)
    heuristic_objective: float = float("nan")  # objective of the MIP start
    bound: float = float("nan")  # HiGHS' dual bound on the objective
    nodes: int = 0  # branch-and-bound nodes explored
    lp_iterations: int = 0  # simplex iterations
    limits: MilpLimits | None = None
    window: float = float("nan")  # T_N − T_hm − t_start: the time eq. 5 fits the routes into
    compile_time: float = 0.0  # cvxpy: compilation (first use of a shape) + parameter mapping, s

    def report(self) -> dict[str, object]:
        """Status, objective, bound, gap and work of the solve (for the plan file / CLI)."""
        return {"status": self.status, "objective": self.objective, "bound": self.bound,
                "gap": self.mip_gap, "nodes": self.nodes, "solve_time": self.solve_time,
                "build_time": self.build_time, "compile_time": self.compile_time,
                "heuristic_objective": self.heuristic_objective,
                "makespan": self.makespan, "total_time": self.total_time,
                "gap_target": self.limits.mip_rel_gap if self.limits else None,
                "node_limit": self.limits.max_nodes if self.limits else None,
                "max_binaries": self.limits.max_binaries if self.limits else None,
                "lp_iterations": self.lp_iterations, "window": self.window,
                "time_scale": self.makespan / self.window if self.window > 0 else None,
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


@dataclass
class _Graph:
    """Eq. 4's graph: per drone its local vertices [o_d, h_d, tasks…], the weight matrix w_ij|d
    over them and the service times s_j|d of its tasks. Built over the mission's whole fleet
    and task list; ``active`` drones and ``needed`` tasks are the ones this call assigns."""

    vehicles: list[Vehicle]
    nodes: list[TaskNode]
    local_tasks: list[list[int]]  # drone → global task index of local vertex 2, 3, …
    matrices: list[np.ndarray]
    service: list[list[float]]
    active: list[bool]
    needed: list[bool]

    def shape(self, integer: bool) -> Shape:
        return Shape(len(self.nodes), tuple(tuple(m) for m in self.local_tasks), integer)

    def mine(self, d: int) -> list[int]:
        """Local vertices (>= 2) of the needed tasks of active drone d."""
        if not self.active[d]:
            return []
        return [2 + i for i, q in enumerate(self.local_tasks[d]) if self.needed[q]]

    def weights(self, edges: Sequence[tuple[int, int, int]]) -> np.ndarray:
        """w_ij|d (0 for a drone not assigned in this call: its route o_d → h_d costs nothing)."""
        return np.array([self.matrices[d][i, k] if self.active[d] else 0.0 for d, i, k in edges])

    def services(self) -> np.ndarray:
        """s_j|d in the order of :meth:`Shape.x_pairs`."""
        return np.array([s for d in range(len(self.vehicles)) for s in self.service[d]])

    def allowed(self) -> np.ndarray:
        """Upper bound of x_j|d: 1 if drone d is assigned in this call and task j is needed."""
        return np.array([1.0 if self.active[d] and self.needed[q] else 0.0
                         for d, mine in enumerate(self.local_tasks) for q in mine])

    def makespan_bound(self) -> float:
        """M_lo = max_j min_d (w_{o_d j} + s_j|d + w_{j h_d}) over the needed tasks and active
        drones: every task costs its cheapest capable drone at least that round trip (a valid
        bound that tightens the weak LP)."""
        best = [min(self.matrices[d][0, 2 + i] + self.service[d][i] + self.matrices[d][2 + i, 1]
                    for d in range(len(self.vehicles)) if self.active[d]
                    for i, qq in enumerate(self.local_tasks[d]) if qq == q)
                for q in range(len(self.nodes)) if self.needed[q]]
        return max(best, default=0.0)

    def n_edges(self) -> int:
        """Edge binaries of the assigned part (what HiGHS' root node works on after presolve)."""
        sizes = [len(self.mine(d)) for d in range(len(self.vehicles)) if self.active[d]]
        return sum(n * (n + 1) + 1 for n in sizes)


def _graph(mission: Mission, vehicle_ids: Sequence[str], task_ids: Sequence[str] | None,
           origins: Mapping[str, Sequence[float]]) -> _Graph:
    """The graph of the whole fleet and task list; ``vehicle_ids`` / ``task_ids`` are active."""
    nodes = task_nodes(mission)
    wanted = set(n.id for n in task_nodes(mission, task_ids))
    active_ids = set(vehicle_ids)
    local_tasks, matrices, services = [], [], []
    for veh in mission.vehicles:
        src = np.asarray(origins.get(veh.id, veh.start), dtype=float)
        home = np.asarray(veh.start, dtype=float)
        mine = [q for q, node in enumerate(nodes) if veh.can_serve(node.requires)]
        verts: list[TaskNode | np.ndarray] = [src, home] + [nodes[q] for q in mine]
        mat = np.zeros((len(verts), len(verts)))
        if veh.id in active_ids:
            for i, a in enumerate(verts):
                for k, b in enumerate(verts):
                    if i != k and i != 1 and k != 0:  # nothing leaves h_d or enters o_d
                        if i < 2 or k < 2 or (nodes[mine[i - 2]].id in wanted
                                              and nodes[mine[k - 2]].id in wanted):
                            mat[i, k] = _edge_time(veh, a, b)
        local_tasks.append(mine)
        matrices.append(mat)
        services.append([service_time(nodes[q], veh) for q in mine])
    return _Graph(list(mission.vehicles), nodes, local_tasks, matrices, services,
                  active=[v.id in active_ids for v in mission.vehicles],
                  needed=[n.id in wanted for n in nodes])


def _local_search(graph: _Graph, total_weight: float) -> list[list[int]]:
    """Local-search tours of the assigned part, as local vertices of the whole graph."""
    drones = [d for d in range(len(graph.vehicles)) if graph.active[d]]
    keep = {d: [0, 1, *graph.mine(d)] for d in drones}
    needed = [q for q in range(len(graph.nodes)) if graph.needed[q]]
    index = {q: n for n, q in enumerate(needed)}
    tours = local_search_routes(
        [graph.matrices[d][np.ix_(keep[d], keep[d])] for d in drones],
        [[graph.service[d][i - 2] for i in keep[d][2:]] for d in drones],
        [[index[graph.local_tasks[d][i - 2]] for i in keep[d][2:]] for d in drones],
        len(needed), total_weight)
    out: list[list[int]] = [[] for _ in graph.vehicles]
    for d, tour in zip(drones, tours, strict=True):
        out[d] = [keep[d][i] for i in tour]
    return out


def _mip_start(graph: _Graph, shape: Shape, tours: Sequence[Sequence[int]],
               total_weight: float) -> tuple[dict[str, np.ndarray], float]:
    """(z, f, x, M) of the local-search tours and their objective (4a)."""
    edges, pairs = shape.edges(), shape.x_pairs()
    edge_of = {e: n for n, e in enumerate(edges)}
    x_of = {p: n for n, p in enumerate(pairs)}
    z, f, x = np.zeros(len(edges)), np.zeros(len(edges)), np.zeros(len(pairs))
    routes = []
    for d, tour in enumerate(tours):
        remaining = len(tour)
        for i, k in zip([0, *tour], [*tour, 1], strict=True):
            z[edge_of[(d, i, k)]] = 1.0
            f[edge_of[(d, i, k)]] = remaining
            if k >= 2:
                x[x_of[(d, graph.local_tasks[d][k - 2])]] = 1.0
                remaining -= 1
        if graph.active[d]:
            routes.append(route_cost(graph.matrices[d], tour, graph.service[d]))
    makespan = max(max(routes, default=0.0), graph.makespan_bound())
    value = makespan + total_weight * sum(routes)
    return {"z": z, "f": f, "x": x, "M": np.array([makespan])}, value


def _highs_options(lim: MilpLimits, integer: bool, verbose: bool) -> dict[str, Any]:
    """HiGHS options, passed through cvxpy: the gap target and node limit of ``lim``, one
    thread and a fixed seed (the same incumbent on any machine), the wall-clock last resort."""
    options: dict[str, Any] = {"output_flag": bool(verbose), "threads": 1, "random_seed": 0,
                               "time_limit": float(lim.time_limit)}
    if not integer:  # the LP relaxation: only its bound is needed
        return options | {"solver": "ipm", "run_crossover": "off"}  # ipm 3–4x simplex here
    return options | {
        "mip_rel_gap": float(lim.mip_rel_gap), "mip_max_nodes": int(lim.max_nodes),
        "mip_heuristic_effort": 0.0,
        # the sub-MIP heuristics mostly re-find the MIP start here
        "mip_heuristic_run_rins": False, "mip_heuristic_run_rens": False,
        "mip_heuristic_run_root_reduced_cost": False,
        "mip_heuristic_run_feasibility_jump": False}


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

    The cvxpy model is the one of the whole fleet and task list (cached): drones and tasks left
    out of this call are switched off by its parameters (x_j|d <= 0, Σ_d x_j|d >= 0, zero
    weights), so every subset — an attrition reassignment in flight — reuses one compilation.
    """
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
    graph = _graph(mission, [v.id for v in vehicles], [n.id for n in nodes], origins)
    # MIP start: greedy insertion + local search (a feasible, usually near-optimal tour)
    tours = _local_search(graph, total_weight)
    integer = graph.n_edges() <= lim.max_binaries
    shape = graph.shape(integer)
    t_prep = time.perf_counter() - t0
    eq4 = model(shape)  # cached per shape; the first use imports cvxpy and builds the problem
    t_model = time.perf_counter() - t0 - t_prep
    start, heuristic_value = _mip_start(graph, shape, tours, total_weight)
    res = eq4.solve(Eq4Data(graph.weights(eq4.edges), graph.services(), graph.allowed(),
                            np.array(graph.needed, dtype=float), graph.makespan_bound()),
                    total_weight, start if integer else None,
                    _highs_options(lim, integer, verbose), verbose)
    res.compile_time += t_model
    t_build = t_prep + res.compile_time
    if not integer:  # too large for HiGHS' root node: the tours, certified by the LP bound
        bound = res.objective if res.status == "optimal" else float("nan")
        gap = (heuristic_value - bound) / heuristic_value if heuristic_value > 0 and \
            np.isfinite(bound) else float("nan")
        log.info("assignment model has %d edge binaries (> %d): local-search tours, gap %.1f%% "
                 "to the LP bound", graph.n_edges(), lim.max_binaries, 100 * gap)
        return _make_assignment(mission, graph, tours, origins, t_start, heuristic_value,
                                bound, gap, "heuristic", 0, lim, heuristic_value, t_build,
                                res, [])
    tours, objective, gap, warnings = _incumbent(graph, eq4.edges, res, start["z"],
                                                 heuristic_value, lim)
    return _make_assignment(mission, graph, tours, origins, t_start, objective, res.bound, gap,
                            res.status, res.nodes, lim, heuristic_value, t_build, res, warnings)


def _incumbent(graph: _Graph, edges: Sequence[tuple[int, int, int]], res: Eq4Result,
               start_z: np.ndarray, heuristic_value: float, lim: MilpLimits
               ) -> tuple[list[list[int]], float, float, list[str]]:
    """HiGHS' answer as tours (or the MIP start when HiGHS stopped before taking it), with its
    objective, gap and warnings."""
    objective, gap = res.objective, res.gap
    if res.z is not None:
        used = np.round(res.z).astype(int)
    elif res.status == "infeasible":
        raise AssignmentError(f"assignment MILP is {res.status}")
    else:  # stopped before HiGHS took the MIP start on: the start is a feasible assignment
        used = np.round(start_z).astype(int)
        objective, gap = heuristic_value, float("nan")
    found, cycles = _extract_tours(edges, used, len(graph.vehicles))
    if cycles:  # cannot happen with the flow constraints; say so rather than fly a subtour
        raise AssignmentError("subtour elimination failed: cycles "
                              f"{[[graph.local_tasks[d][i - 2] for i in c] for d, c in cycles]}")
    warnings: list[str] = []
    if res.status == "time_limit":
        warnings.append(f"MILP stopped at its {lim.time_limit:g} s wall-clock limit (gap "
                        f"{gap:.1%}): this assignment depends on the machine's speed")
        log.warning("assignment MILP hit the %g s wall-clock limit (gap %.1f%%): the result "
                    "depends on the machine's load", lim.time_limit, 100 * gap)
    return [found[d] for d in range(len(graph.vehicles))], objective, gap, warnings


def _make_assignment(
    mission: Mission, graph: _Graph, tours: Sequence[Sequence[int]],
    origins: Mapping[str, Sequence[float]], t_start: float, objective: float, bound: float,
    gap: float, status: str, nodes_explored: int, lim: MilpLimits, heuristic_value: float,
    t_build: float, res: Eq4Result, warnings: list[str],
) -> Assignment:
    """Timed routes of the chosen tours (local vertices of ``graph``) and the solver's
    figures."""
    routes: dict[str, list[TaskVisit]] = {}
    returns: dict[str, float] = {}
    for d, veh in enumerate(graph.vehicles):
        if not graph.active[d]:
            continue
        if any(i >= 2 and not graph.needed[graph.local_tasks[d][i - 2]] for i in tours[d]):
            raise AssignmentError(f"{veh.id}: the MILP routed a task that was not asked for")
        src = np.asarray(origins.get(veh.id, veh.start), dtype=float)
        route = [graph.nodes[graph.local_tasks[d][i - 2]] for i in tours[d]]
        visits, back = time_route(veh, route, src, t_start)
        routes[veh.id] = visits
        returns[veh.id] = back
    for q, node in enumerate(graph.nodes):
        if graph.needed[q] and not any(v.task_id == node.id for vs in routes.values()
                                       for v in vs):
            raise AssignmentError(f"task {node.id!r} not assigned")
    horizon = mission.horizon - mission.timing.home_hold
    for vid, back in returns.items():
        if back > horizon + 1e-9:
            warnings.append(f"{vid}: route ends at {back:.2f} s, after T_N − T_hm = "
                            f"{horizon:.2f} s at nominal limits")
    makespan_val = max(returns.values()) - t_start if returns else 0.0
    total_val = sum(b - t_start for b in returns.values())
    log.info("MILP %s: makespan %.2f s, total %.2f s, gap %.2g, %d nodes, build %.3f s "
             "(cvxpy %.3f s), solve %.3f s", status, makespan_val, total_val, gap,
             nodes_explored, t_build, res.compile_time, res.solve_time)
    return Assignment(
        routes=routes, return_times=returns, objective=objective,
        makespan=makespan_val, total_time=total_val, solve_time=res.solve_time,
        build_time=t_build, status=status, warnings=warnings, rounds=1, mip_gap=gap,
        heuristic_objective=heuristic_value, bound=bound, nodes=nodes_explored,
        lp_iterations=res.lp_iterations, limits=lim, compile_time=res.compile_time,
        window=horizon - t_start,
    )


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
