# 20 % packet loss in both directions on the link, for the whole flight (from boot).
# `executor dry-run --faults scenarios/faults/packet_loss_20.yaml` (every vehicle).
clock: boot
events:
  - {at: 0, kind: packet_loss, percent: 20, direction: both}
