"""The workspace geofence (K3): geometry, upload with the mission protocol, read-back and
comparison, fence parameters per flavour, and the failures said in one line."""

from __future__ import annotations

import numpy as np
import pytest
from fake_vehicle import FakeVehicle, Param, ardupilot_dialect
from ports import free_block, free_port
from test_params import AP_DEFAULTS, PX4_DEFAULTS, _copy

from vehicles.driver import VehicleDriver
from vehicles.fence import FenceError, FenceSpec
from vehicles.frames import Geodetic, enu_to_geodetic, geodetic_to_enu
from vehicles.link import mavlink

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
WS_MIN, WS_MAX = (-10.0, -20.0, 0.0), (30.0, 25.0, 12.0)


def test_fence_spec_from_workspace() -> None:
    home = enu_to_geodetic(ORIGIN, (3.0, 4.0, 1.5))  # on a 1.5 m rise
    spec = FenceSpec.from_workspace(ORIGIN, WS_MIN, WS_MAX, home)
    corners = [geodetic_to_enu(ORIGIN, v)[:2] for v in spec.vertices]
    assert np.allclose(corners, [(-10, -20), (30, -20), (30, 25), (-10, 25)], atol=1e-6)
    assert spec.max_altitude == pytest.approx(12.0 - 1.5, abs=1e-3)
    items = spec.items()
    assert len(items) == 4 and all(i.param1 == 4 for i in items)
    assert all(i.command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION for i in items)
    assert all(i.frame == mavlink.MAV_FRAME_GLOBAL for i in items)
    assert items[0].lat_e7 == round(spec.vertices[0].lat * 1e7)
    with pytest.raises(FenceError, match="not above home"):
        FenceSpec.from_workspace(ORIGIN, WS_MIN, (30.0, 25.0, 1.0), home)
    with pytest.raises(FenceError, match="no horizontal extent"):
        FenceSpec.from_workspace(ORIGIN, WS_MIN, (-10.0, 25.0, 12.0), home)


def _driver(port: int, flavour: str) -> VehicleDriver:
    return VehicleDriver("uav1", f"udpin://127.0.0.1:{port}", flavour, ORIGIN)


def _upload(fake: FakeVehicle, flavour: str, **kwargs):
    drv = _driver(fake.gcs_port, flavour)
    try:
        drv.connect(5.0)
        spec = FenceSpec.from_workspace(ORIGIN, WS_MIN, WS_MAX, ORIGIN)
        return drv.upload_fence(spec, timeout=0.4, retries=4, **kwargs)
    finally:
        drv.close()


def test_px4_fence_upload_read_back_and_parameters() -> None:
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS)) as fake:
        report = _upload(fake, "px4")
        stored = fake.fence
        params = {k: p.value for k, p in fake.params.items()}
    assert len(stored) == 4
    assert all(m.mission_type == mavlink.MAV_MISSION_TYPE_FENCE for m in stored)
    assert all(m.command == 5001 and m.param1 == 4 and m.frame == 0 for m in stored)
    assert params["GF_ACTION"] == 2 and params["GF_MAX_VER_DIST"] == pytest.approx(12.0)
    assert report.vertices == 4 and report.parameters == {"GF_MAX_VER_DIST": 12.0,
                                                           "GF_ACTION": 2.0}
    assert "4-vertex inclusion polygon" in report.describe()


def test_ardupilot_fence_parameters() -> None:
    with FakeVehicle(free_block(41), params=_copy(AP_DEFAULTS), encoding="c_cast",
                     autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                     dialect=ardupilot_dialect()) as fake:
        _upload(fake, "ardupilot", action="land")
        params = {k: p.value for k, p in fake.params.items()}
    assert params["FENCE_ENABLE"] == 1 and params["FENCE_TYPE"] == 5  # max alt + polygon
    assert params["FENCE_ACTION"] == 2 and params["FENCE_ALT_MAX"] == pytest.approx(12.0)


def test_lost_item_requests_are_recovered() -> None:
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS), fence_drop_requests=2) as fake:
        _upload(fake, "px4")
        assert len(fake.fence) == 4 and all(m is not None for m in fake.fence)


def test_refused_upload_is_named() -> None:
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS),
                     fence_ack=mavlink.MAV_MISSION_NO_SPACE) as fake:
        with pytest.raises(FenceError, match="uav1: fence upload refused: MAV_MISSION_NO_SPACE"):
            _upload(fake, "px4")


def test_read_back_difference_is_named() -> None:
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS), fence_corrupt=True) as fake:
        with pytest.raises(FenceError, match="uav1: fence item 0 read back as vertex"):
            _upload(fake, "px4")


def test_vehicle_that_does_not_answer_the_mission_protocol() -> None:
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS), fence_drop_requests=100) as fake:
        with pytest.raises(FenceError, match="no answer .the first item request. after 4"):
            _upload(fake, "px4")


def test_fence_parameter_out_of_range_is_named() -> None:
    params = _copy(PX4_DEFAULTS)
    params["GF_MAX_VER_DIST"] = Param(mavlink.MAV_PARAM_TYPE_REAL32, 0.0, 0.0, 5.0)
    with FakeVehicle(free_block(41), params=params) as fake:
        from vehicles.params import ParamError

        with pytest.raises(ParamError, match="GF_MAX_VER_DIST: set 12, the vehicle keeps 0"):
            _upload(fake, "px4")


def test_unknown_action_is_refused() -> None:
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS)) as fake:
        with pytest.raises(FenceError, match="fence action 'explode'"):
            _upload(fake, "px4", action="explode")


def test_driver_places_the_ceiling_above_its_own_home() -> None:
    """The ceiling is the workspace top measured above *this* vehicle's HOME_POSITION."""
    drv = _driver(free_port(), "px4")
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    home = enu_to_geodetic(ORIGIN, (5.0, 5.0, 2.0))
    msg = mav.home_position_encode(int(home.lat * 1e7), int(home.lon * 1e7),
                                   int(home.alt * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
    drv.tracker(mav.decode(bytearray(msg.pack(mav))), 0.0)
    spec = drv.workspace_fence(ORIGIN, WS_MIN, WS_MAX)
    assert spec.max_altitude == pytest.approx(10.0, abs=0.01)
    empty = _driver(free_port(), "px4")
    with pytest.raises(FenceError, match="uav1: no home position"):
        empty.workspace_fence(ORIGIN, WS_MIN, WS_MAX)


def test_download_leaves_late_acks_of_the_upload_behind() -> None:
    """Regression (flight2, 400 ms link): the upload's MISSION_ACK repeated by PX4 for each
    repeat of the last item, and MAV_MISSION_ERROR for a late earlier item, arrive after the
    read-back's MISSION_REQUEST_LIST: they are not its answer ("fence download refused:
    MAV_MISSION_ACCEPTED" before the fix)."""
    late = (mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_ACCEPTED,
            mavlink.MAV_MISSION_ERROR, mavlink.MAV_MISSION_INVALID_SEQUENCE)
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS), fence_late_acks=late) as fake:
        report = _upload(fake, "px4")
        assert report.vertices == 4 and fake.fence_late_acks == ()


def test_download_refusal_is_named() -> None:
    """A MISSION_REQUEST_LIST refused (ArduPilot: MAV_MISSION_UNSUPPORTED, a list it does not
    have) is still a refusal, said at once."""
    late = (mavlink.MAV_MISSION_UNSUPPORTED,)
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS), fence_late_acks=late) as fake:
        with pytest.raises(FenceError, match="uav1: fence download refused: "
                                             "MAV_MISSION_UNSUPPORTED"):
            _upload(fake, "px4")


def test_upload_acknowledged_after_a_late_request_for_an_earlier_item() -> None:
    """Regression (flight2): PX4 re-requests an item every 250 ms; on a slow link a repeat of
    the request for item 2 reaches us after the request for item 3, just before the final
    ack. Every item went out at least once: the ack is taken ("acknowledged before all 4
    items were sent" before the fix)."""
    with FakeVehicle(free_block(41), params=_copy(PX4_DEFAULTS), fence_late_request=True) as fake:
        report = _upload(fake, "px4")
        assert report.vertices == 4 and not fake.fence_late_request
        assert len(fake.fence) == 4
