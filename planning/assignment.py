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

Speed: min-max objectives have weak LP bounds, so HiGHS alone needs seconds. A greedy insertion +
relocate/2-opt heuristic gives a MIP start (pinned once through cvxpy parameters, then passed to
HiGHS by ``warm_start=True``); HiGHS then improves/certifies it to ``mip_rel_gap`` (5 %) within
``time_limit`` (0.2 s). At the limit the incumbent is used and its gap reported
(:attr:`Assignment.mip_gap`, :attr:`Assignment.status`).
"""

from __future__ import annotations

import logging
import time
import warnings as warnings_mod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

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
    build_time: float  # graph + weights + cvxpy model, s
    status: str
    warnings: list[str] = field(default_factory=list)
    rounds: int = 1  # HiGHS solves (the pinned MIP start, then the MILP)
    mip_gap: float = float("nan")  # HiGHS' final relative gap (<= mip_rel_gap when optimal)
    heuristic_objective: float = float("nan")  # objective of the MIP start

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


def assign_tasks(
    mission: Mission,
    vehicle_ids: Sequence[str] | None = None,
    task_ids: Sequence[str] | None = None,
    origins: Mapping[str, Sequence[float]] | None = None,
    t_start: float = 0.0,
    total_weight: float = 0.1,
    time_limit: float = 0.2,
    mip_rel_gap: float = 0.05,
) -> Assignment:
    """Solve the MILP (eq. 4, balanced, subtour-free) for ``vehicle_ids`` and ``task_ids``.

    ``origins`` gives each drone's position at ``t_start`` (default: its mission ``start``); the
    route ends at the mission ``start`` (home). Defaults plan every drone and every task.
    Raises :class:`AssignmentError` if a task has no capable drone or HiGHS finds no solution.
    """
    import cvxpy as cp
    import scipy.sparse as sp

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

    def rows(select) -> tuple[list[int], list[int]]:
        r, c = [], []
        for e, edge in enumerate(edges):
            key = select(edge)
            if key is not None:
                r.append(key)
                c.append(e)
        return r, c

    # x_j|d index: (d, q) pairs
    x_index: dict[tuple[int, int], int] = {}
    for d, mine in enumerate(local_tasks):
        for q in mine:
            x_index[(d, q)] = len(x_index)
    n_x = len(x_index)

    def glob(d: int, local: int) -> int:
        return local_tasks[d][local - 2]

    in_r, in_c = rows(lambda e: x_index[(e[0], glob(e[0], e[2]))] if e[2] >= 2 else None)
    out_r, out_c = rows(lambda e: x_index[(e[0], glob(e[0], e[1]))] if e[1] >= 2 else None)
    a_in = sp.csr_matrix((np.ones(len(in_r)), (in_r, in_c)), shape=(n_x, n_edges))
    a_out = sp.csr_matrix((np.ones(len(out_r)), (out_r, out_c)), shape=(n_x, n_edges))
    src_r, src_c = rows(lambda e: e[0] if e[1] == 0 else None)
    snk_r, snk_c = rows(lambda e: e[0] if e[2] == 1 else None)
    a_src = sp.csr_matrix((np.ones(len(src_r)), (src_r, src_c)), shape=(n_drones, n_edges))
    a_snk = sp.csr_matrix((np.ones(len(snk_r)), (snk_r, snk_c)), shape=(n_drones, n_edges))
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

    z = cp.Variable(n_edges, boolean=True)
    f = cp.Variable(n_edges, nonneg=True)
    x = cp.Variable(n_x)
    makespan = cp.Variable(nonneg=True)
    z_lo = cp.Parameter(n_edges)  # pins z to the heuristic tour for the MIP start, then 0
    z_hi = cp.Parameter(n_edges)  # ... and 1
    route = a_route @ z + x_drone @ cp.multiply(s_vec, x)
    # constant lower bound on the makespan: every task costs its cheapest capable drone at
    # least a round trip origin → task → home plus its service (tightens the weak LP bound)
    round_trip = [
        min(matrices[d][0, 2 + local_tasks[d].index(q)] + service[d][q]
            + matrices[d][2 + local_tasks[d].index(q), 1]
            for d in range(n_drones) if q in service[d])
        for q in range(n_tasks)
    ]
    cons = [
        a_in @ z == x,
        a_out @ z == x,
        x <= 1,
        x_task @ x >= 1,
        a_src @ z == 1,
        a_snk @ z == 1,
        route <= makespan,
        makespan >= max(round_trip, default=0.0),
        a_src @ f == x_drone @ x,
        a_in @ f - a_out @ f == x,
        f <= cp.multiply(cap, z),
        f >= cp.multiply(floor, z),
        z >= z_lo,
        z <= z_hi,
    ]
    problem = cp.Problem(cp.Minimize(makespan + total_weight * cp.sum(route)), cons)

    # MIP start: greedy insertion + local search, pinned and solved once (instant), then the
    # real MILP warm-starts from it (cvxpy passes the previous solution to HiGHS)
    heuristic = _heuristic_routes(matrices, [[service[d][q] for q in local_tasks[d]]
                                             for d in range(n_drones)], local_tasks,
                                  n_tasks, total_weight)
    pinned = np.zeros(n_edges)
    for d, tour in enumerate(heuristic):
        for i, k in zip([0] + tour, tour + [1], strict=True):
            pinned[index[(d, i, k)]] = 1.0
    t_build = time.perf_counter() - t0
    t1 = time.perf_counter()
    z_lo.value, z_hi.value = pinned, pinned
    problem.solve(solver=cp.HIGHS, warm_start=True, output_flag=False)
    heuristic_value = float(problem.value) if problem.value is not None else float("inf")
    z_lo.value, z_hi.value = np.zeros(n_edges), np.ones(n_edges)
    try:
        # with a near-optimal MIP start HiGHS' own primal heuristics only cost time; at the
        # time limit the incumbent (at least the MIP start) is used and the gap reported
        warnings_mod.filterwarnings("ignore", message="Solution may be inaccurate")
        problem.solve(solver=cp.HIGHS, warm_start=True, time_limit=time_limit,
                      mip_rel_gap=mip_rel_gap, mip_heuristic_effort=0.0, output_flag=False)
    except cp.error.SolverError as exc:
        raise AssignmentError(f"HiGHS failed on the assignment MILP: {exc}") from None
    t_solve = time.perf_counter() - t1
    info = getattr(problem.solver_stats, "extra_stats", None)  # highspy HighsInfo
    gap = float(getattr(info, "mip_gap", float("nan")))
    if z.value is None:
        raise AssignmentError(f"assignment MILP is {problem.status}")
    if problem.status not in ("optimal", "optimal_inaccurate"):
        log.info("assignment MILP stopped with status %s (time limit %.1f s): using the best "
                    "tour found", problem.status, time_limit)
    zv = np.round(z.value).astype(int)
    tours, cycles = _extract_tours(edges, zv, n_drones)
    if cycles:  # cannot happen with the flow constraints; say so rather than fly a subtour
        raise AssignmentError(
            f"subtour elimination failed: cycles {[[glob(d, i) for i in c] for d, c in cycles]}")
    iterations = 2
    log.debug("MILP: heuristic %.3f, optimum %.3f", heuristic_value, float(problem.value))

    routes: dict[str, list[TaskVisit]] = {}
    returns: dict[str, float] = {}
    warnings: list[str] = []
    for d, veh in enumerate(vehicles):
        order = [glob(d, i) for i in tours[d]]
        src = np.asarray(origins.get(veh.id, veh.start), dtype=float)
        visits, back = time_route(veh, [nodes[q] for q in order], src, t_start)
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
    log.info("MILP %s: makespan %.2f s, total %.2f s, %d edges, build %.3f s, solve %.3f s",
             problem.status, makespan_val, total_val, n_edges, t_build, t_solve)
    return Assignment(
        routes=routes, return_times=returns, objective=float(problem.value),
        makespan=makespan_val, total_time=total_val, solve_time=t_solve, build_time=t_build,
        status=str(problem.status), warnings=warnings, rounds=iterations, mip_gap=gap,
        heuristic_objective=heuristic_value,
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
    """Greedy cheapest insertion of tasks (fewest capable drones first), then relocate and
    2-opt moves while J = max_d R_d + γ Σ_d R_d decreases. Tours in local vertex indices."""
    n_drones = len(matrices)
    local_of = [{q: 2 + i for i, q in enumerate(tasks)} for tasks in local_tasks]
    tours: list[list[int]] = [[] for _ in range(n_drones)]

    def objective(candidate: list[list[int]]) -> float:
        costs = [_route_cost(matrices[d], candidate[d], services[d]) for d in range(n_drones)]
        return max(costs) + total_weight * sum(costs)

    order = sorted(range(n_tasks), key=lambda q: sum(q in lo for lo in local_of))
    for q in order:
        best: tuple[float, int, int] | None = None
        for d in range(n_drones):
            if q not in local_of[d]:
                continue
            for pos in range(len(tours[d]) + 1):
                trial = [list(t) for t in tours]
                trial[d].insert(pos, local_of[d][q])
                value = objective(trial)
                if best is None or value < best[0] - 1e-12:
                    best = (value, d, pos)
        assert best is not None
        tours[best[1]].insert(best[2], local_of[best[1]][q])
    current = objective(tours)
    improved = True
    while improved:
        improved = False
        for d in range(n_drones):  # relocate one task anywhere
            for i in range(len(tours[d])):
                q = local_tasks[d][tours[d][i] - 2]
                for e in range(n_drones):
                    if q not in local_of[e]:
                        continue
                    for pos in range(len(tours[e]) + (0 if e == d else 1)):
                        trial = [list(t) for t in tours]
                        trial[d].pop(i)
                        trial[e].insert(pos, local_of[e][q])
                        value = objective(trial)
                        if value < current - 1e-9:
                            tours, current, improved = trial, value, True
                            break
                    if improved:
                        break
                if improved:
                    break
            if improved:
                break
        if improved:
            continue
        for d in range(n_drones):  # 2-opt within a tour
            n = len(tours[d])
            for i in range(n - 1):
                for k in range(i + 1, n):
                    trial = [list(t) for t in tours]
                    trial[d][i:k + 1] = reversed(trial[d][i:k + 1])
                    value = objective(trial)
                    if value < current - 1e-9:
                        tours, current, improved = trial, value, True
                        break
                if improved:
                    break
            if improved:
                break
    return tours
