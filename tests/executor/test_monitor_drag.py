"""A gust on the mock: the pushed vehicle's drag estimate is frozen while it is being
corrected and its k is back within 10 % of its value before the gust afterwards."""

from __future__ import annotations

import pytest
from ports import free_block


@pytest.mark.slow
def test_a_gust_freezes_the_drag_estimate_during_the_recovery(tmp_path, turbine_plan):
    from test_monitor import fly_monitored, gust_faults

    plan = turbine_plan
    duration = 1.5
    vid, t_gust, faults = gust_faults(plan, tmp_path, duration)
    from executor.monitor.monitor import MonitorOptions

    f = fly_monitored(plan, 2.0, tmp_path, free_block(60), faults,
                      MonitorOptions(wait_for_solvers=False))  # faults on the arming clock
    frozen = [e for e in f.log.events_of("drag_frozen") if e.vehicle == vid]
    thawed = [e for e in f.log.events_of("drag_thawed") if e.vehicle == vid]
    assert frozen, f"{vid}: no drag freeze (gust at t={t_gust:.2f} s)"
    k_before = frozen[0].fields["k"]
    assert frozen[0].t >= t_gust - 0.5
    # back within 10 % of its value before once the recovery is over (the thaw)
    assert thawed and thawed[0].t > frozen[0].t, f"{vid}: never thawed"
    assert abs(thawed[0].fields["k"] - k_before) <= 0.1 * k_before
    # and the disturbance did not drag it down afterwards (the failure: 1.0 -> 0.44 under
    # this gust); after the thaw it adapts as in any flight, towards the airframe's drag
    k_end = f.flight.drag_estimates()[vid].k
    assert k_end >= 0.9 * k_before, (k_before, k_end)
