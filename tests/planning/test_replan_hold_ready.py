"""A single-drone replan without a checked minimum-jerk correction in hand makes its hold before
the search: at the deadline the hold is handed over at once (made after the search, its braking
trajectory and exact safety check ran past the deadline on a loaded machine: a late splice)."""

from __future__ import annotations

import numpy as np

from planning.replan import DroneState, Replanner, ReplanRequest, ReplanSettings, route_units
from planning.trajectory import VehicleTrajectory
from tests.planning.test_replan import UNHURRIED, _outward, _request, _transit


def test_the_hold_is_made_before_the_search_and_handed_over_as_made(turbine_plan):
    plan = turbine_plan
    m = plan.mission
    vid, k_s = _transit(plan)
    ref = plan.trajectories[vid]
    other = next(o for o in m.vehicle_ids if o != vid)
    refs = dict(plan.trajectories)
    o = refs[other]
    p = o.p.copy()
    p[k_s:] = ref.p[k_s:]  # the other drone flies this one's path: every rejoin is unsafe
    refs[other] = VehicleTrajectory(other, o.t, p, o.v, o.a, o.yaw)
    out = _outward(ref.p[k_s])
    state = DroneState(ref.p[k_s] + 1.3 * out, ref.v[k_s] + 0.4 * out, np.zeros(3), k_s * m.ts)
    rp = Replanner(m, ReplanSettings(rest_of_mission=False, **UNHURRIED))
    made: list = []
    order: list[str] = []
    hold, rejoin = rp._hold, rp._rejoin

    def spy_hold(*a, **kw):
        order.append("hold")
        made.append(hold(*a, **kw))
        return made[-1]

    def spy_rejoin(*a, **kw):
        order.append("search")
        return rejoin(*a, **kw)

    rp._hold, rp._rejoin = spy_hold, spy_rejoin
    req = _request(plan, vid, k_s, state, refs)
    assert isinstance(req, ReplanRequest) and req.route == route_units(plan.assignment[vid])
    res = rp.replan(req)
    assert res.result == "hold" and res.method == "hold"
    # made once, before the first optimiser window, and handed over as made
    assert order.count("hold") == 1 and order[0] == "hold" and "search" in order, order
    assert res.trajectory is made[0].trajectory and res.safety == made[0].safety
    assert res.message == f"{vid}: holds position (no replanned trajectory passed the checks)"
    # with the search's notes and solve time, not the empty ones it was made with
    assert any(f"unsafe dis.{vid}.{other}" in a for a in res.attempts), res.attempts
    assert res.solve_time > 0.0 and res.total_time >= res.solve_time
