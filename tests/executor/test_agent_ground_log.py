"""The ground station in agent mode logs each agent's statuses on ``/vehicles/<id>/state``; a
status that arrives after a later one (the bus, or stamped on the station's clock just before
the mission clock took over) is stale and not logged: a flight log's channel never runs
backwards (regression: a loaded ``dry-run --agents`` wrote t = -0.102 s after 0.256 s and the
log could not be read)."""

from __future__ import annotations

import socket

from fly_support import mission_on_ports, out_and_back_plan, taskless
from ports import free_block, free_port

from executor.agent import protocol as proto
from executor.agent.ground import GroundStation
from executor.bus.bus import Bus
from executor.bus.messages import VehicleStatus
from executor.log.flightlog import read_flight_log


def _status(t: float) -> VehicleStatus:
    return VehicleStatus(vehicle="uav1", t_mission=t, position=(1.0, 2.0, 1.0),
                         velocity=(0.0, 0.0, 0.0), mode="OFFBOARD", armed=True, yaw=0.3,
                         plan_version=1, landed="IN_AIR", station=proto.agent_station("uav1"))


def test_a_late_status_is_not_logged_out_of_order(tmp_path) -> None:
    plan = out_and_back_plan(taskless(mission_on_ports(free_block(3))))
    bus = Bus.open(plan.mission.name,
                   listen=[f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"])
    gs = GroundStation(plan, bus, log_path=tmp_path / "ground.mcap")
    try:
        gs.mission_offset = 0.0  # the mission clock has started
        for t in (1.0, 1.5, 1.2, 2.0):  # the one at 1.2 s comes late
            gs._on_status(_status(t))
        assert gs.statuses["uav1"].t_mission == 2.0
    finally:
        gs.close()
        bus.close()
    log = read_flight_log(tmp_path / "ground.mcap")  # refuses a channel that runs backwards
    assert list(log.vehicles["uav1"].t) == [1.0, 1.5, 2.0]
