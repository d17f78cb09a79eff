"""Local search for the assignment of paper eq. 4: the MIP start handed to HiGHS, and the
answer itself for models too large for HiGHS' root node (see :mod:`planning.assignment`).

Tours are lists of local task vertices (>= 2) of one drone; ``mat`` is that drone's weight
matrix w_ij|d over its local vertices [o_d, h_d, tasks…] and ``service`` its s_j|d.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from itertools import chain

import numpy as np


def route_cost(mat: np.ndarray, tour: Sequence[int], service: Sequence[float]) -> float:
    """R_d of a tour of local task vertices (>= 2) from source 0 to sink 1."""
    if not tour:
        return float(mat[0, 1])
    total = mat[0, tour[0]] + mat[tour[-1], 1]
    total += sum(mat[a, b] for a, b in zip(tour[:-1], tour[1:], strict=True))
    return float(total + sum(service[i - 2] for i in tour))


def local_search_routes(
    matrices: Sequence[np.ndarray],
    services: Sequence[Sequence[float]],
    local_tasks: Sequence[Sequence[int]],
    n_tasks: int,
    total_weight: float,
) -> list[list[int]]:
    """A MIP start: greedy regret insertion of the tasks (fewest capable drones first), then
    local search while J = max_d R_d + γ Σ_d R_d decreases: relocate a task (any drone, any
    place), swap two tasks of different drones, move a segment of 2–3 tasks within a tour
    (or-opt) and 2-opt. Deterministic; tours in local vertex indices.

    One function: the moves share the tours and the objective's running sums, which apart
    they would pass on every call."""
    n_drones = len(matrices)
    local_of = [{q: 2 + i for i, q in enumerate(tasks)} for tasks in local_tasks]
    tours: list[list[int]] = [[] for _ in range(n_drones)]
    costs = [route_cost(matrices[d], [], services[d]) for d in range(n_drones)]

    def total(cs: Sequence[float]) -> float:
        return max(cs) + total_weight * sum(cs)

    def cost(d: int, tour: Sequence[int]) -> float:
        return route_cost(matrices[d], tour, services[d])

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
