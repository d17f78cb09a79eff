"""The eq. 4 MILP written in cvxpy: optimal against brute force, one tour per drone, the compiled
problem reused per shape, HiGHS silent."""

from __future__ import annotations

import itertools

import pytest

from planning import assignment, assignment_milp
from planning.assignment import assign_tasks, task_nodes
from planning.assignment_search import route_cost

GAMMA = 0.1


def _brute_force(mission, vehicle_ids, task_ids, origins) -> float:
    """min over every split of the tasks to capable drones and every order of
    max(M_lo, max_d R_d) + γ Σ_d R_d: the objective (4a) by enumeration."""
    graph = assignment._graph(mission, vehicle_ids, task_ids, origins)
    m_lo = graph.makespan_bound()
    best = float("inf")
    drones = [d for d, v in enumerate(mission.vehicles) if v.id in vehicle_ids]
    tasks = [q for q, node in enumerate(task_nodes(mission)) if node.id in task_ids]
    choices = [[d for d in drones if q in graph.local_tasks[d]] for q in tasks]
    for owner in itertools.product(*choices):
        per_drone = [[2 + graph.local_tasks[d].index(q) for q, o in zip(tasks, owner,
                                                                         strict=True) if o == d]
                     for d in drones]
        routes = []
        for d, mine in zip(drones, per_drone, strict=True):
            routes.append(min(route_cost(graph.matrices[d], list(p), graph.service[d])
                              for p in itertools.permutations(mine)))
        best = min(best, max(max(routes), m_lo) + GAMMA * sum(routes))
    return best


@pytest.mark.parametrize("vehicle_ids, task_ids", [
    (["uav1", "uav2"], ["T1", "T5", "T9", "B1"]),
    (["uav1", "uav2", "uav3"], ["T2", "T4", "T6", "T8", "B1"]),
])
def test_the_milp_is_optimal_against_brute_force(turbine, vehicle_ids, task_ids):
    origins = {"uav1": [0.5, -2.0, 2.0]}
    a = assign_tasks(turbine, vehicle_ids=vehicle_ids, task_ids=task_ids, origins=origins,
                     mip_rel_gap=0.0, total_weight=GAMMA)
    assert a.status == "optimal"
    assert a.objective == pytest.approx(_brute_force(turbine, vehicle_ids, task_ids, origins),
                                        rel=1e-6)
    assert a.bound <= a.objective + 1e-6
    assert a.heuristic_objective >= a.objective - 1e-9  # HiGHS started from the local search


def test_the_model_names_the_papers_equations_and_is_cached_per_mission(turbine):
    assign_tasks(turbine)
    shape = assignment._graph(turbine, turbine.vehicle_ids, None, {}).shape(True)
    eq4 = assignment_milp.model(shape)
    assert assignment_milp.model(shape) is eq4  # compiled once, reused
    assert {"4b in", "4b out", "4c", "4d", "4e", "makespan"} <= set(eq4.constraints)
    assert eq4.problem.is_dpp()
    # attrition: the survivors, where they are, with the tasks left, are the same shape (the
    # lost drone and the served tasks are switched off by parameters)
    later = assignment._graph(turbine, ["uav1", "uav3"], ["T1", "T2", "B1"],
                              {"uav3": [1.0, 1.0, 3.0]})
    assert assignment_milp.model(later.shape(True)) is eq4
    assert later.allowed().sum() < len(later.shape(True).x_pairs())


def test_a_cached_shape_gives_the_answer_of_a_fresh_compile(turbine):
    origins = {"uav1": [1.0, -1.5, 2.5], "uav3": [-1.0, 2.0, 1.5]}
    ids = ["uav1", "uav3"]
    assign_tasks(turbine, vehicle_ids=ids, task_ids=["T1", "B1"])  # same shape, other weights
    cached = assign_tasks(turbine, vehicle_ids=ids, task_ids=["T1", "B1"], origins=origins)
    assignment_milp.clear_cache()
    fresh = assign_tasks(turbine, vehicle_ids=ids, task_ids=["T1", "B1"], origins=origins)
    assert cached.task_order() == fresh.task_order()
    assert cached.objective == pytest.approx(fresh.objective, rel=1e-9)


def test_highs_is_silent_unless_verbose(turbine, capfd):
    assignment_milp.clear_cache()
    assign_tasks(turbine, vehicle_ids=["uav1", "uav2"], task_ids=["T1", "T2", "B1"])
    out, err = capfd.readouterr()
    assert "HiGHS" not in out + err and "Running" not in out + err
    assign_tasks(turbine, vehicle_ids=["uav1", "uav2"], task_ids=["T1", "T2", "B1"],
                 verbose=True)
    out, err = capfd.readouterr()
    assert "HiGHS" in out + err
