"""One reassignment solver for every loss (presence parameters per drone), the solver graphs
a plan leaves in the cache, and what the flight's preparation waits for."""

from __future__ import annotations

import numpy as np
import pytest

from planning.optimizer import OptimizerOptions, TrajectoryOptimizer, clear_cache, disk_cache
from planning.replan import Replanner, ReplanSettings

SMALL = ReplanSettings(buckets=(20,), mission_buckets=(1.0,))


def _x(opt: TrajectoryOptimizer, m, ids) -> np.ndarray:
    """Samples of ``ids`` (each circling its start, 0.5 m, out of phase) packed as the
    decision vector of ``opt``."""
    from planning.optimizer import StateGuess

    k = opt.steps + 1
    guess = {}
    for v in ids:
        phase = np.linspace(0.0, np.pi, k)[:, None] + list(m.vehicle_ids).index(v)
        p = np.asarray(m.vehicle(v).start, float)[None] + 0.5 * np.hstack(
            [np.cos(phase), np.sin(phase), 0.2 + 0.0 * phase])
        guess[v] = StateGuess(p, np.zeros((k, 3)), np.zeros((k, 3)))
    return opt.pack(guess)


def test_every_drone_present_is_the_plain_graph(turbine):
    m = turbine
    opts = OptimizerOptions()
    plain = TrajectoryOptimizer(m, steps=40, options=opts, cache=False)
    both = TrajectoryOptimizer(m, steps=40, options=opts, cache=False, presence=True)
    ids = list(m.vehicle_ids)
    units = set(plain.task_units)
    rho = plain.smooth_robustness(_x(plain, m, ids), plain._params({}, 0, units))
    rho_p = both.smooth_robustness(_x(both, m, ids), both._params({}, 0, units))
    assert rho_p == pytest.approx(rho, abs=1e-9)


def test_an_absent_drone_is_the_survivors_graph_with_it_fixed(turbine):
    """Drone uav2 absent 50 m above its start: the presence graph's ρ̃ is the one of
    the survivors' own solver with uav2 fixed there (its ws/obs/hm and task disjuncts
    switched off, the survivors' separation from it kept), for any set of active units the
    survivors may serve."""
    m = turbine
    lost = "uav2"
    survivors = [v for v in m.vehicle_ids if v != lost]
    # far above everything: outside the workspace (uav2's ws spec, were it present, fails)
    here = np.asarray(m.vehicle(lost).start, float) + np.array([0.0, 0.0, 50.0])
    rp = Replanner(m, SMALL)
    units = rp.servable(survivors)
    opts = OptimizerOptions()
    own = TrajectoryOptimizer(m, vehicle_ids=survivors, task_ids=units, steps=40,
                              fixed_ids=[lost], options=opts, cache=False)
    every = TrajectoryOptimizer(m, task_ids=rp.servable(m.vehicle_ids), steps=40,
                                options=opts, cache=False, presence=True)
    for active in (set(units), set(units[:2])):
        rho = own.smooth_robustness(_x(own, m, survivors), own._params(
            {lost: here[None]}, 0, {u for u in own.task_units if u in active}))
        x = _x(every, m, m.vehicle_ids)
        k = every.steps + 1
        sl = every._slices[lost]
        x[sl[0]] = np.repeat(here[None], k, 0).reshape(-1, order="F")
        x[sl[1]] = 0.0
        x[sl[2]] = 0.0
        rho_p = every.smooth_robustness(x, every._params(
            {}, 0, {u for u in every.task_units if u in active}, absent={lost: here}))
        assert rho_p == pytest.approx(rho, abs=1e-6), active
        # with uav2 present there its ws spec binds: the switch is real
        assert every.smooth_robustness(x, every._params(
            {}, 0, {u for u in every.task_units if u in active})) < rho - 1.0


def test_the_flight_waits_for_one_reassignment_solver_not_one_per_loss(turbine):
    rp = Replanner(turbine, SMALL)
    steps = rp.prepare_steps(turbine.vehicle_ids, warm=False)
    groups = [s.group for s in steps]
    assert groups.count("reassignment") == 1
    assert not any(g.startswith("loss ") for g in groups)
    shape = next(s.shape for s in steps if s.group == "reassignment")
    assert shape.presence and shape.vehicle_ids == tuple(turbine.vehicle_ids)
    assert not shape.fixed_ids
    old = Replanner(turbine, ReplanSettings(buckets=(20,), mission_buckets=(1.0,),
                                            presence_reassignment=False))
    assert sum(s.group.startswith("loss ") for s in old.prepare_steps(
        turbine.vehicle_ids, warm=False)) == len(turbine.vehicle_ids)


def test_absent_needs_a_presence_solver(turbine):
    opt = TrajectoryOptimizer(turbine, vehicle_ids=["uav1"], task_ids=(), steps=10,
                              fixed_ids=["uav2", "uav3"], cache=False)
    with pytest.raises(ValueError, match="presence"):
        opt.solve({}, absent={"uav1": None})


def test_the_graphs_a_plan_leaves_are_what_the_flight_loads(turbine, tmp_path, monkeypatch):
    """``cache_graphs`` (what ``executor plan`` runs) stores every solver graph the flight's
    preparation builds: the flight's replanner then loads each (none is built again)."""
    monkeypatch.setenv("STLFLEET_SOLVER_CACHE", str(tmp_path / "solvers"))
    rp = Replanner(turbine, SMALL)
    seen: list[tuple[int, int]] = []
    built = rp.cache_graphs(on_step=lambda i, n, step, now: seen.append((i, n)))
    assert built > 0 and seen and seen[-1][0] == seen[-1][1]
    assert rp.cache_graphs() == 0  # all there now
    files = set(disk_cache.cache_dir().glob("*.nlp"))
    clear_cache()  # no solver of this process's own cache (built by another test)
    fresh = Replanner(turbine, SMALL)
    for step in fresh.prepare_steps(turbine.vehicle_ids, warm=False):
        if step.shape is not None:
            assert fresh.solver(step.shape).opt.cached, step.label
    assert set(disk_cache.cache_dir().glob("*.nlp")) == files
