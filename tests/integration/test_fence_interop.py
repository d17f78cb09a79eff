"""The geofence across the boundary (contract K3): VehicleDriver.workspace_fence/upload_fence
against the mock's mission protocol and breach actions, both flavours."""

from __future__ import annotations

import pytest
from interop import (
    Flying,
    connect,
    fleet,
    hold_row,
    mission_origin,
    specs,
    velocity_setpoint,
    wait_for,
)

from vehicles.fence import MissionClient, compare

WS_MIN, WS_MAX = (-10.0, -10.0, 0.0), (10.0, 10.0, 8.0)  # ENU m from vehicle 0's home


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_fence_upload_read_back_and_parameters(autopilot):
    with fleet(specs(1, autopilot)) as f:
        drv = connect(f.urls[0], autopilot)
        try:
            fence = drv.workspace_fence(mission_origin(), WS_MIN, WS_MAX)
            assert fence.max_altitude == pytest.approx(8.0, abs=0.01)
            report = drv.upload_fence(fence, action="hold")
            assert report.vertices == 4
            # a second, independent download gives the same items (the mock stored them)
            again = MissionClient(drv.link, "uav1").download()
            compare(fence.items(), again, "uav1")
            held = drv.read_params(list(report.parameters))
        finally:
            drv.close()
    if autopilot == "px4":  # navigator/geofence_params: GF_ACTION 2 = Hold mode
        assert held == {"GF_MAX_VER_DIST": pytest.approx(8.0, abs=0.01), "GF_ACTION": 2}
    else:  # AC_Fence: FENCE_TYPE 1|4 (max altitude, polygon), FENCE_ACTION 4 = Brake or Land
        assert held == {"FENCE_TYPE": 5, "FENCE_ALT_MAX": pytest.approx(8.0, abs=0.01),
                        "FENCE_ACTION": 4, "FENCE_ENABLE": 1}


def test_px4_setpoint_beyond_the_fence_is_stopped_in_hold():
    with fleet(specs(1, "px4")) as f:
        drv = connect(f.urls[0], "px4")
        try:
            drv.upload_fence(drv.workspace_fence(mission_origin(), WS_MIN, WS_MAX), action="hold")
            drv.set_param("MPC_XY_VEL_MAX", 3.0)  # a gentle approach: a short stopping distance
            with Flying(drv, altitude=3.0) as fly:
                fly.target = hold_row(16.0, 0.0, -3.0)  # 6 m north of the fence
                wait_for(lambda: drv.state().mode == "AUTO.LOITER", "PX4 geofence Hold")
                wait_for(lambda: _speed(drv) < 0.3, "the vehicle to stop")
                north = float(drv.state().position_ned[0])
                assert drv.state().armed
                assert 9.0 < north < 13.0, f"stopped at {north:.1f} m north (fence at 10 m)"
        finally:
            drv.close()


def test_ardupilot_fence_refuses_outside_targets_and_brakes_on_a_breach():
    with fleet(specs(1, "ardupilot")) as f:
        drv = connect(f.urls[0], "ardupilot")
        try:
            drv.upload_fence(drv.workspace_fence(mission_origin(), WS_MIN, WS_MAX), action="hold")
            with Flying(drv, altitude=3.0) as fly:
                # a position target outside an enabled fence is rejected (ModeGuided::
                # set_destination -> check_destination_within_fence): the vehicle stays
                start = drv.state().position_ned.copy()
                fly.target = hold_row(16.0, 0.0, -3.0)
                wait_for(lambda: drv.state().mode != "GUIDED" or fly.stream.sent > 60,
                         "targets streamed")
                assert drv.state().mode == "GUIDED"
                assert abs(float(drv.state().position_ned[0]) - float(start[0])) < 1.0
                # a velocity target flies through it: FENCE_ACTION 4 brakes (AC_PosControl
                # shapes the stop with KPa = jerk/accel: about 1.5 s of decay from 1 m/s)
                fly.target = velocity_setpoint(drv, 1.0, 0.0, 0.0)
                wait_for(lambda: drv.state().mode == "BRAKE", "ArduPilot fence Brake")
                wait_for(lambda: _speed(drv) < 0.3, "the vehicle to stop")
                north = float(drv.state().position_ned[0])
                assert drv.state().armed
                assert 9.5 < north < 13.0, f"stopped at {north:.1f} m north (fence at 10 m)"
        finally:
            drv.close()


def _speed(drv) -> float:
    v = drv.state().velocity_ned
    return float((v[0] ** 2 + v[1] ** 2) ** 0.5) if v is not None else 99.0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
@pytest.mark.parametrize("link", [("--latency", "400"),
                                  ("--latency", "400", "--packet-loss", "20,both")],
                         ids=["latency400", "latency400-loss20"])
def test_fence_upload_on_a_slow_and_lossy_link(autopilot, link):
    """Regression (flight2): with 400 ms one-way latency both ends repeat themselves (PX4
    re-requests every 250 ms) and the repeats arrive late: the upload is taken once every item
    went out, the read-back leaves the late acks behind. Twice in a row, as a flight that
    retries would (before the fix: "fence download refused: MAV_MISSION_ACCEPTED", then
    "acknowledged before all 4 items were sent" from the first upload's late acks)."""
    with fleet(specs(1, autopilot, extra=link)) as f:
        drv = connect(f.urls[0], autopilot)
        try:
            fence = drv.workspace_fence(mission_origin(), WS_MIN, WS_MAX)
            for _ in range(2):
                report = drv.upload_fence(fence, action="hold")
                assert report.vertices == 4
            compare(fence.items(), MissionClient(drv.link, "uav1").download(), "uav1")
        finally:
            drv.close()
