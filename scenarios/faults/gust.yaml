# A 1-cosine gust w(t) = A/2 (1 - cos(2 pi t / T)) on uav3, A = 8 m/s towards the west (bearing
# 269°, clockwise from north: along its path), T = 1.5 s, 16.8 s after arming. For the plan of
# `executor plan scenarios/wind_turbine.yaml` that is mission time ~5.5 s (arming is ~11.3 s
# before mission time 0 on the PX4 mock), in the middle of uav3's flight between its two tasks
# (t 4.15 -> 8.4 s): on the mock's PX4 SIH-like airframe (linear drag 1 /s, so the push is
# drag x wind) it is pushed > 1 m (η) off its plan, replanned alone and rejoins its plan for its
# second task; the flight is still SATISFIED (8 m/s: a margin over the 7 m/s of the demo's own
# gust). Placed as `executor demo` places its gust (executor/cli/commands/demo.py gust_time); for
# another plan, place it from that plan:
# `at` = the dry run's arming-to-mission-start interval + the mission time of the gust.
#   executor dry-run plan.mcap --speedup 2 --faults uav3=scenarios/faults/gust.yaml
clock: arming
events:
  - {at: 16.8, kind: gust, bearing_deg: 269, magnitude: 8.0, duration: 1.5}
