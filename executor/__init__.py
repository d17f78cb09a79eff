"""Ground-station side of stlfleet: CLI, flight loop, monitor, replanning, bus, log, analysis."""
