"""plan.mcap is stamped at the plan's creation wall time plus mission time (not 1970)."""

from __future__ import annotations

import time

from mcap.reader import make_reader

from planning import plan_io
from planning.plan_io import read_plan, write_plan


def _stamps(path):
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.publish_time)
                for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def test_plan_messages_carry_the_creation_wall_time(turbine_plan, tmp_path):
    before = time.time_ns()
    path = write_plan(turbine_plan, tmp_path / "plan.mcap")
    created = turbine_plan.stats[plan_io.CREATED_KEY]
    assert created >= before - 10**9 * 3600 * 24 * 365  # a real date, whenever the plan was made
    stamps = _stamps(path)
    assert all(log >= created and pub == log for _t, log, pub in stamps)
    for vid, traj in turbine_plan.trajectories.items():
        poses = sorted(log for topic, log, _ in stamps if topic == plan_io.POSE_PREFIX + vid)
        assert len(poses) == len(traj.t)
        assert abs((poses[-1] - created) / 1e9 - traj.t[-1]) < 1e-6  # mission time after it
    # the stamp is part of the plan: read back and written again, the stamps are the same
    again = write_plan(read_plan(path), tmp_path / "again.mcap")
    assert sorted(_stamps(again)) == sorted(stamps)
