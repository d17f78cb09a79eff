"""A vehicle its autopilot stopped at the fence is recovered: watched, landed by the executor
once the autopilot's action is over (event ``recover``, during the mission), disarmed on the
ground; every parameter the flight changed (GCS-loss failsafe, fence) is put back on every
vehicle, read back from the mocks themselves. Monitor ON; PX4 and ArduPilot mocks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from flight_free_ports import free_tcp_port, mission_on_free_ports
from fly_support import fly_watched, out_and_back, out_and_back_plan, taskless

from executor.monitor.monitor import MonitorOptions
from vehicles.driver import VehicleDriver

pytestmark = pytest.mark.slow
SPEEDUP = 4.0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_vehicle_stopped_at_the_fence_is_recovered_and_its_parameters_restored(
        tmp_path, autopilot) -> None:
    mission = taskless(mission_on_free_ports(autopilot))
    plan = out_and_back_plan(mission)
    ts, t0 = mission.ts, 3.0
    start = plan.trajectories["uav1"].sample(t0)[0]
    away = out_and_back("uav1", start, ts, 6.0, np.array([0.0, 3.0, 0.0]), yaw=0.3,
                        hover=0.0, move=6.0)
    away = replace(away, t=away.t + t0)
    restored: dict[str, dict[str, float]] = {}  # vehicle -> values the flight put back
    held: dict[str, dict[str, float]] = {}  # vehicle -> what its mock holds afterwards
    flights = []
    spliced: list[int] = []

    def setup(flight, monitor) -> None:
        flights.append(flight)

        def tick(t) -> None:  # (the hook sees the latest tick: one may be skipped)
            if t.k is not None and t.k >= 20 and not spliced:  # at 1 s: north from 3 s
                spliced.append(flight.splice("uav1", away, t0))
        flight.add_tick_callback(tick)

    def read_back() -> None:  # after the flight, before the mocks stop, on a fresh link
        for e in flights[0].events:
            if e.kind in ("gcs_failsafe", "fence_restored") and "restored" in e.fields:
                restored.setdefault(e.vehicle, {}).update(e.fields["restored"])
        for vid, want in restored.items():
            v = mission.vehicle(vid)
            drv = VehicleDriver(vid, v.url, v.autopilot, mission.world.origin, sysid=v.sysid)
            drv.open()
            try:
                assert drv.link.wait_heartbeat(5.0)
                got = drv.read_params(list(want), retries=5)
            finally:
                drv.close()
            held[vid] = {k: float(got[k]) for k in want}

    result, flight, log, monitor, states = fly_watched(
        plan, SPEEDUP, tmp_path, free_tcp_port(), setup=setup, before_probe=read_back,
        monitor_options=MonitorOptions(prebuild=False, lost_timeout=5.0, replan=False))
    assert spliced, "uav1 was not sent away"
    assert result.lost == ["uav1"], result.lost
    (rec,) = log.events_of("recover", "uav1")
    (end,) = log.events_of("mission_end")
    assert rec.t < end.t, (rec.t, end.t)  # recovered during the mission, not at its end
    assert log.events_of("disarmed", "uav1")
    for s in states.values():
        assert s.safe, s.describe()
    assert not result.airborne
    # every changed parameter restored, per vehicle, as the mocks say
    assert set(restored) == set(mission.vehicle_ids), restored
    if autopilot == "ardupilot":
        assert all("FENCE_ENABLE" in r and "FS_GCS_ENABLE" in r for r in restored.values())
    else:
        assert all("NAV_DLL_ACT" in r for r in restored.values())
    assert held == restored, (held, restored)
