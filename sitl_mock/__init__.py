"""A PX4-like (and ArduPilot-like) mock autopilot speaking real MAVLink 2 over loopback UDP."""

import os

os.environ.setdefault("MAVLINK20", "1")
