"""The mission clock waits for the start conditions (Flight.add_start_condition): the fleet
holds at its first samples meanwhile, says what it waits for, and gives up after
``start_wait_timeout`` landing everyone; an interrupt during the wait lands everyone. Monitor
ON; every vehicle's end state asked of the mock itself."""

from __future__ import annotations

import numpy as np
import pytest
from flight_free_ports import free_tcp_port, mission_on_free_ports
from fly_support import fly_watched, out_and_back_plan

from executor.analysis.verdict import exit_code
from executor.flight.flight import FlightOptions

pytestmark = pytest.mark.slow
SPEEDUP = 4.0


class FakeCondition:
    """Not ready for ``wait`` s of flight clock after it is first asked, with progress."""

    def __init__(self, flight, wait: float) -> None:
        self.flight = flight
        self.wait = wait
        self.first: float | None = None
        self.asked_during_mission = False

    def __call__(self) -> tuple[bool, str]:
        now = self.flight.clock.now()
        if self.flight.streamer is not None and self.flight.streamer.mission_start is not None:
            self.asked_during_mission = True
        if self.first is None:
            self.first = now
        done = min(3, int(3 * (now - self.first) / self.wait)) if self.wait > 0 else 3
        return now - self.first >= self.wait, f"{done}/3 vehicles"


def _fly(tmp_path, wait: float, options: FlightOptions | None = None, interrupt=False):
    plan = out_and_back_plan(mission_on_free_ports())
    conds = []

    def setup(flight, monitor) -> None:
        c = FakeCondition(flight, wait)
        conds.append(c)
        flight.add_start_condition("replanner", c)
        if interrupt:
            def on_event(ev) -> None:
                if ev.kind == "start_wait":
                    flight.interrupt()
            flight.add_event_callback(on_event)

    result, flight, log, monitor, states = fly_watched(
        plan, SPEEDUP, tmp_path, free_tcp_port(), options=options, setup=setup)
    return plan, result, flight, log, states, conds[0]


def _all_safe(states) -> None:
    assert states and all(s.safe for s in states.values()), \
        [s.describe() for s in states.values()]


def test_the_clock_waits_at_the_first_samples_until_the_condition_is_met(tmp_path) -> None:
    plan, result, flight, log, states, cond = _fly(tmp_path, wait=4.0)
    assert result.ok, result.problems
    _all_safe(states)
    kinds = [e.kind for e in log.events]
    (wait_ev,) = log.events_of("start_wait")
    assert wait_ev.fields["name"] == "replanner" and "waiting for replanner" in wait_ev.text
    assert log.events_of("start_progress"), kinds  # refreshed: 1/3, 2/3 ...
    assert {e.fields["detail"] for e in log.events_of("start_progress")} <= \
        {"1/3 vehicles", "2/3 vehicles"}
    (met,) = log.events_of("start_condition_met")
    assert met.fields["name"] == "replanner" and met.fields["waited"] >= 4.0
    assert kinds.index("arrived") < kinds.index("start_wait") \
        < kinds.index("start_condition_met") < kinds.index("mission_start")
    assert not cond.asked_during_mission
    # held at the first samples meanwhile: streamed the first sample, stayed there (the
    # log's times are all mission seconds)
    t0, t1 = wait_ev.t, met.t
    assert t1 - t0 >= 4.0
    for vid, traj in plan.trajectories.items():
        v = log.vehicles[vid]
        sent = (v.setpoint_t >= t0) & (v.setpoint_t <= t1)
        assert sent.sum() > 0.8 * (t1 - t0) / plan.mission.ts, vid
        assert np.allclose(v.setpoint_p[sent], traj.p[0], atol=1e-6), vid
        flown = (v.t >= t0 + 0.5) & (v.t <= t1)
        err = np.linalg.norm(v.position[flown] - traj.p[0], axis=1)
        # (PX4 wanders 0.3–0.4 m in hover; the mission would have taken it 1 m away)
        assert flown.sum() > 0 and err.max() < 0.8, (vid, err.max())


def test_a_condition_never_met_lands_everyone_after_the_deadline(tmp_path) -> None:
    opts = FlightOptions(start_wait_timeout=3.0)
    plan, result, flight, log, states, _c = _fly(tmp_path, wait=1e9, options=opts)
    assert not result.ok and not result.mission_started
    assert any("did not start: replanner not ready after 3 s" in p for p in result.problems), \
        result.problems
    assert exit_code(result, None) == 1
    assert log.events_of("start_wait") and not log.events_of("mission_start")
    assert log.events_of("landed")
    _all_safe(states)


def test_an_interrupt_during_the_wait_lands_everyone(tmp_path) -> None:
    plan, result, flight, log, states, _c = _fly(tmp_path, wait=1e9, interrupt=True)
    assert result.interrupted == 1 and not result.mission_started
    kinds = [e.kind for e in log.events]
    assert kinds.index("start_wait") < kinds.index("interrupt") < kinds.index("hold") \
        < kinds.index("land")
    _all_safe(states)
