# A 1-cosine gust w(t) = A/2 (1 - cos(2 pi t / T)), A = 22 m/s towards the west (bearing 265°,
# clockwise from north), T = 1.5 s, 7.95 s after arming. For the wind-turbine plan of
# `executor plan scenarios/wind_turbine.yaml` (arming is ~2.7 s before mission time 0) that is
# t ~ 5.25 s, while uav3 crosses in front of the blade from its east side to its west side: it is
# pushed along its path > 1 m (η) off its plan, replans alone and rejoins it for the west sweep.
# The times depend on the plan and on how long before t = 0 the vehicles arm (the flight's
# transit gate: the time between "all vehicles armed" and "mission clock started" that a dry
# run prints, in simulated seconds); `at` = that interval + the mission time of the crossing.
# tests/executor/test_monitor.py places its gust from the plan.
#   executor dry-run plan.mcap --faults uav3=scenarios/faults/gust.yaml --speedup 2
clock: arming
events:
  - {at: 7.95, kind: gust, bearing_deg: 265, magnitude: 22.0, duration: 1.5}
