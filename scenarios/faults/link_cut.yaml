# The vehicle's link is cut for good 9 s after arming: nothing in either direction any more.
# With the replanning test mission of tests/executor/test_monitor.py (arming ~2.7 s before
# mission time 0) that is t ~ 6.3 s, while uav1 dwells in T1, its last target. The monitor marks
# it lost after --lost-timeout and reassigns T1 to a survivor.
# `executor dry-run --faults uav1=scenarios/faults/link_cut.yaml`.
clock: arming
events:
  - {at: 9.0, kind: link_cut, duration: forever}
