# The vehicle's link is cut for good 5.7 s after arming (mission time ~3 s with the wind-turbine
# plan; arming is ~2.7 s before t = 0): nothing in either direction any more (the mock then
# holds and lands as PX4 does on offboard loss). The monitor marks it lost after --lost-timeout
# (event vehicle_lost) and reassigns its remaining tasks to the others; on the 13 s mission
# some do not fit in the time left and are reported (event tasks_dropped, with the reasons).
#   executor dry-run plan.mcap --faults uav1=scenarios/faults/link_cut.yaml
clock: arming
events:
  - {at: 5.7, kind: link_cut, duration: forever}
