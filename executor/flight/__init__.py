"""The flight: the mission clock and setpoint streamer, the phases (connect, preflight,
takeoff and transit, mission, bring-down), the gates, interrupts and end states."""
