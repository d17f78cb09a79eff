"""Arming refused *temporarily* is tried again: PX4 answers MAV_RESULT_TEMPORARILY_REJECTED
("Arming denied: Offboard signal lost") after a gap in the setpoint stream — a ground station
starved by its machine for a few hundred milliseconds — and arms once the stream is heard again.
A regression test: such a gap used to abort the whole flight ("nothing took off")."""

from __future__ import annotations

import pytest
from fly_support import fly_with_mocks, mission_on_ports, out_and_back_plan, taskless
from ports import free_block

from executor.flight.takeoff import MAV_RESULT_TEMPORARILY_REJECTED

pytestmark = pytest.mark.slow


def test_arming_refused_for_a_lost_offboard_signal_is_tried_again(tmp_path) -> None:
    plan = out_and_back_plan(taskless(mission_on_ports(free_block(60))))
    calls: list[str] = []

    def setup(flight) -> None:
        drv = flight.drivers["uav2"]
        original = drv.arm

        def arm_after_a_gap():
            if calls:
                calls.append("again")
                return original()
            calls.append("gap")
            streamer = flight.streamer
            segment = streamer.segments["uav2"]
            streamer.segments["uav2"] = None  # 1.6 vehicle s without setpoints (> COM_OF_LOSS_T)
            try:
                # on the flight's clock, which the mocks follow in lockstep: a wall-time sleep
                # on a loaded machine can pass with the vehicles held, and no gap seen
                flight.clock.sleep(1.6)
                return original()  # refused: the offboard signal is lost
            finally:
                streamer.segments["uav2"] = segment

        drv.arm = arm_after_a_gap

    states: dict = {}
    result, _flight, log = fly_with_mocks(plan, 5.0, tmp_path, setup=setup, probe=states)
    assert calls[:2] == ["gap", "again"], calls
    assert result.ok, result.problems
    arms = [c for c in log.vehicles["uav2"].commands
            if c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM" and c["params"][0] == 1.0]
    assert arms[0]["result"] == "MAV_RESULT_TEMPORARILY_REJECTED", arms
    assert arms[-1]["result"] == "MAV_RESULT_ACCEPTED", arms
    assert [e.vehicle for e in log.events_of("arm_retry")] == ["uav2"]
    assert MAV_RESULT_TEMPORARILY_REJECTED == 1
    for s in states.values():
        assert s.safe, s.describe()
