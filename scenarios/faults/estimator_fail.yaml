# The position estimate is bad from boot for 60 s (EKF_STATUS_REPORT flags 0x00A7 on the
# ArduPilot flavour, ESTIMATOR_STATUS without position flags on PX4): arming is refused, so the
# ground station's preflight must refuse too and say which flag.
#   executor dry-run plan.mcap --faults uav1=scenarios/faults/estimator_fail.yaml
clock: boot
events:
  - {at: 0, kind: estimator_fail, duration: 60}
