# 20 % packet loss in both directions on the link, for the whole flight (from boot).
# The preflight check refuses links losing more than 10 % by default: raise that limit to fly.
#   executor dry-run plan.mcap --faults scenarios/faults/packet_loss_20.yaml   (every vehicle)
clock: boot
events:
  - {at: 0, kind: packet_loss, percent: 20, direction: both}
