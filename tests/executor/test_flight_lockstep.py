"""A ground station that the machine stops for a moment, flying mocks in lockstep: the mocks
wait for it instead of failing safe (sitl_mock.lockstep)."""

from __future__ import annotations

import time

import pytest
from fly_support import fly_with_mocks, mission_on_ports, out_and_back_plan, taskless
from ports import free_block

from executor.flight.flight import Flight

SPEEDUP = 5.0
STALL_WALL_S = 0.6  # 3 s of vehicle time at x5: three times PX4's COM_OF_LOSS_T


class StalledFlight(Flight):
    """The streamer thread is stopped for STALL_WALL_S once, at mission tick 40 (t = 2 s), as
    a descheduled ground station is."""

    def start_streamer(self) -> None:
        super().start_streamer()
        stalled: list[int] = []

        def stall(j: int, t_mission: float, sent: dict) -> None:
            if t_mission == t_mission and t_mission >= 2.0 and not stalled:
                stalled.append(j)
                time.sleep(STALL_WALL_S)

        assert self.streamer is not None
        self.streamer.tick_listeners.append(stall)


def _fly(tmp_path, lockstep: bool):
    plan = out_and_back_plan(taskless(mission_on_ports(free_block(70))))
    states: dict = {}
    result, flight, log = fly_with_mocks(plan, SPEEDUP, tmp_path, flight_class=StalledFlight,
                                         probe=states, lockstep=lockstep)
    return result, flight, log, states


@pytest.mark.slow
def test_a_stalled_ground_station_in_lockstep_loses_nobody(tmp_path) -> None:
    result, flight, log, states = _fly(tmp_path, lockstep=True)
    assert result.ok and not result.lost, (result.problems, result.lost)
    assert not log.events_of("offboard_lost") and not log.events_of("vehicle_lost")
    assert flight.clock.slip >= 0.8 * STALL_WALL_S  # the clock waited for the stalled tick
    assert flight.streamer is not None and flight.streamer.skipped == 0
    assert all(s.safe for s in states.values()), [s.describe() for s in states.values()]


@pytest.mark.slow
def test_the_same_stall_without_lockstep_fails_the_vehicles_safe(tmp_path) -> None:
    """What the lockstep prevents: the mocks' clocks run on, 3 s without a setpoint."""
    result, flight, log, states = _fly(tmp_path, lockstep=False)
    assert not result.ok
    assert result.lost, result.problems
    # the clock did not wait for the stalled tick: outside lockstep only the vehicles' own
    # clocks pace it (executor.flight.pace), and theirs ran on
    assert flight.clock.lockstep is None and flight.pace is not None
    assert flight.clock.slip < 0.5 * STALL_WALL_S, flight.clock.slip
    assert all(s.safe for s in states.values()), [s.describe() for s in states.values()]
