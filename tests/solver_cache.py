"""Warm the replanner's on-disk solver cache for a mission, as ``executor plan`` leaves it.

A plain module (not a conftest) so that any test may import it: ``from solver_cache import
warm_solver_cache`` (``conftest`` is ambiguous once a sub-folder has its own).
"""

from __future__ import annotations


def warm_solver_cache(mission) -> None:
    """Fill the replanner's on-disk solver cache for ``mission`` (once per test session in
    practice: later calls load it): a flight's replanner is then ready during its takeoff and
    the mission clock starts at the same time after arming in every flight test (the faults of
    the mocks are placed on that clock)."""
    from planning.replan import Replanner

    Replanner(mission).prepare(mission.vehicle_ids, warm=False)
