# A 1-cosine gust towards the north: w(t) = A/2 (1 - cos(2 pi t / T)), A = 12 m/s, T = 2.5 s,
# starting 11.3 s after arming. With the replanning test mission (tests/executor/test_monitor.py:
# the wind turbine without the zoom targets, T_N = 20 s) arming is ~2.7 s before mission time 0,
# so the gust hits uav2 at t ~ 8.6 s, in its transit north of the tower from the east side of the
# blade to the west side, and pushes it > 1 m (η) off its path, away from the tower and the
# others. For `executor dry-run --faults uav2=scenarios/faults/gust_north.yaml`.
clock: arming
events:
  - {at: 11.3, kind: gust, bearing_deg: 0, magnitude: 12.0, duration: 2.5}
