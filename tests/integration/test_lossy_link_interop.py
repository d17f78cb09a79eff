"""A radio link losing 20 % of the packets each way (scenarios/faults/packet_loss_20.yaml) for
the whole session: connect, telemetry, limits, fence and the command sequence of a flight
still go through, acks lost on the way back being confirmed by the vehicle's state.

With three tries per command (round 1) one mode change in 21 failed (0.36³: the ack or the
command lost each time); with five sends confirmed by the heartbeat, five lost commands in a
row (0.2⁵ = 0.03 % per command: this test, with its ~10 commands per autopilot, failed once in
CI); with eight sends 0.2⁸ = 3·10⁻⁶."""

from __future__ import annotations

import pytest
from interop import connect, fleet, mission_origin, specs, wait_for

from vehicles.link import mavlink

LOSSY = ("--packet-loss", "20,both")


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_twenty_percent_lossy_link_still_connects_configures_and_commands(autopilot):
    with fleet(specs(1, autopilot, extra=LOSSY)) as f:
        drv = connect(f.urls[0], autopilot)
        results = []
        drv.commander.on_result = results.append
        try:
            # ArduPilot streams only what it was asked for: the requests all got through
            wait_for(lambda: drv.state().position is not None, "LOCAL_POSITION_NED")
            wait_for(lambda: drv.state().estimator is not None, "the estimator report")
            limits = drv.read_limits()
            assert limits.horizontal_speed == (12.0 if autopilot == "px4" else 10.0)
            report = drv.upload_fence(drv.workspace_fence(mission_origin(), (-20, -20, 0),
                                                          (20, 20, 10)), action="hold")
            assert report.vertices == 4
            if autopilot == "px4":
                modes = ["AUTO.LAND", "AUTO.LOITER"] * 3
            else:
                modes = ["GUIDED", "BRAKE", "GUIDED", "LOITER", "GUIDED", "STABILIZE"]
            for mode in modes:
                drv.set_mode(mode)
                wait_for(lambda m=mode: drv.state().mode == m, f"{mode} in the heartbeat")
            drv.set_mode(drv.autopilot.hold_mode if autopilot == "px4" else "GUIDED")
            drv.arm()
            wait_for(lambda: drv.state().armed, "armed")
            drv.disarm()
            wait_for(lambda: not drv.state().armed, "disarmed")
            h = drv.state().link
        finally:
            drv.close()
    assert 0.1 < h.loss < 0.35, h.describe()  # the link did lose about a fifth downwards
    modes_and_arming = [r for r in results if r.command in (
        mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)]
    assert all(r.accepted for r in modes_and_arming)
