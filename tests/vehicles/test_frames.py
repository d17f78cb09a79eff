"""Frames: ENU <-> NED, yaw, WGS-84 <-> ENU, and vehicles with different homes in one frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicles.frames import (
    Geodetic,
    LocalFrame,
    ecef_to_geodetic,
    enu_to_geodetic,
    enu_to_ned,
    geodetic_to_ecef,
    geodetic_to_enu,
    ned_to_enu,
    origin_from_home,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)

ORIGIN = Geodetic(50.0764, 14.4180, 250.0)


def test_axes_swap_and_flip() -> None:
    assert np.allclose(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    assert np.allclose(ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    rows = np.arange(12.0).reshape(4, 3)
    assert np.allclose(ned_to_enu(enu_to_ned(rows)), rows)


@pytest.mark.parametrize(("enu", "ned"), [(0.0, math.pi / 2), (math.pi / 2, 0.0),
                                          (math.pi, -math.pi / 2), (-math.pi / 2, -math.pi)])
def test_yaw(enu: float, ned: float) -> None:
    # ENU 0 = east = NED +90° (clockwise from north); ENU +90° = north = NED 0
    assert math.isclose(math.cos(yaw_enu_to_ned(enu)), math.cos(ned), abs_tol=1e-12)
    assert math.isclose(math.sin(yaw_enu_to_ned(enu)), math.sin(ned), abs_tol=1e-12)
    back = yaw_ned_to_enu(yaw_enu_to_ned(enu))
    assert math.isclose(math.cos(back), math.cos(enu), abs_tol=1e-12)
    assert math.isclose(math.sin(back), math.sin(enu), abs_tol=1e-12)


def test_ecef_known_point() -> None:
    # the equator at the prime meridian is (a, 0, 0)
    assert np.allclose(geodetic_to_ecef(0.0, 0.0, 0.0), [6378137.0, 0.0, 0.0])
    # the north pole is (0, 0, b)
    assert np.allclose(geodetic_to_ecef(90.0, 0.0, 0.0), [0.0, 0.0, 6356752.314245], atol=1e-3)


@pytest.mark.parametrize("point", [Geodetic(50.0, 14.0, 300.0), Geodetic(-33.9, 151.2, 5.0),
                                   Geodetic(0.0, -179.9, 1000.0)])
def test_ecef_round_trip(point: Geodetic) -> None:
    back = ecef_to_geodetic(geodetic_to_ecef(point.lat, point.lon, point.alt))
    assert abs(back.lat - point.lat) < 1e-9 and abs(back.lon - point.lon) < 1e-9
    assert abs(back.alt - point.alt) < 1e-4


def test_enu_directions() -> None:
    north = Geodetic(ORIGIN.lat + 0.001, ORIGIN.lon, ORIGIN.alt)
    east = Geodetic(ORIGIN.lat, ORIGIN.lon + 0.001, ORIGIN.alt)
    n = geodetic_to_enu(ORIGIN, north)
    e = geodetic_to_enu(ORIGIN, east)
    assert n[1] == pytest.approx(111.25, abs=0.5) and abs(n[0]) < 1e-6  # ~111 km per degree
    assert e[0] == pytest.approx(71.5, abs=0.5) and abs(e[1]) < 0.01  # cos(50°) shorter
    assert n[2] < 0 and e[2] < 0  # the Earth curves away below the tangent plane


def test_enu_to_geodetic_inverts() -> None:
    enu = np.array([123.4, -56.7, 8.9])
    assert np.allclose(geodetic_to_enu(ORIGIN, enu_to_geodetic(ORIGIN, enu)), enu, atol=1e-6)


def test_vehicles_with_different_homes_share_one_frame() -> None:
    """Three vehicles at three homes; the same mission point maps to three different local
    NED points, and each maps back to the one mission point."""
    homes_enu = [np.array([-2.0, -3.0, 0.0]), np.array([40.0, 25.0, 1.5]),
                 np.array([-800.0, 1200.0, -3.0])]
    target = np.array([1.0, 2.0, 5.0])
    locals_ = []
    for h in homes_enu:
        frame = LocalFrame.between(ORIGIN, enu_to_geodetic(ORIGIN, h))
        assert np.allclose(frame.offset, h, atol=1e-6)
        ned = frame.position_to_vehicle(target)
        # relative to its own home, in NED: roughly the ENU difference swapped
        assert np.allclose(ned, enu_to_ned(target - h), atol=0.5)
        assert np.allclose(frame.position_to_mission(ned), target, atol=1e-6)
        # the vehicle's own origin is where its home is in the mission frame
        assert np.allclose(frame.position_to_mission(np.zeros(3)), h, atol=1e-6)
        locals_.append(ned)
    assert not np.allclose(locals_[0], locals_[1])


def test_far_home_rotation_is_accounted_for() -> None:
    """1.2 km away the tangent planes differ by ~0.2 mrad: an exact transform keeps the error
    at mm level where a pure offset would be off by centimetres."""
    h = np.array([-800.0, 1200.0, 0.0])
    frame = LocalFrame.between(ORIGIN, enu_to_geodetic(ORIGIN, h))
    ned = np.array([0.0, 100.0, 0.0])  # 100 m east of the vehicle's home, in its frame
    exact = frame.position_to_mission(ned)
    naive = ned_to_enu(ned) + frame.offset
    assert np.linalg.norm(exact - naive) > 0.005
    # check through the geodetic point: 100 m east in the vehicle's tangent plane
    point = enu_to_geodetic(frame.vehicle_origin, ned_to_enu(ned))
    assert np.allclose(geodetic_to_enu(ORIGIN, point), exact, atol=1e-4)


def test_vectors_and_yaw_through_a_frame() -> None:
    frame = LocalFrame.between(ORIGIN, enu_to_geodetic(ORIGIN, [30.0, -20.0, 0.0]))
    v_enu = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.5]])
    assert np.allclose(frame.vector_to_mission(frame.vector_to_vehicle(v_enu)), v_enu)
    assert np.allclose(frame.vector_to_vehicle(v_enu), [[0, 1, 0], [1, 0, -0.5]], atol=1e-4)
    for yaw in (0.0, 1.0, -2.5, 3.1):
        back = frame.yaw_to_mission(frame.yaw_to_vehicle(yaw))
        assert math.isclose(math.sin(back), math.sin(yaw), abs_tol=1e-12)
        assert math.isclose(math.cos(back), math.cos(yaw), abs_tol=1e-12)
    assert abs(float(frame.yaw_to_vehicle(0.0)) - math.pi / 2) < 1e-4  # east


def test_origin_from_home() -> None:
    origin = enu_to_geodetic(ORIGIN, [10.0, 20.0, 0.0])
    home_ned = np.array([3.0, -4.0, -0.5])  # home 3 m north, 4 m west, 0.5 m up of the origin
    home = enu_to_geodetic(origin, ned_to_enu(home_ned))
    est = origin_from_home(home, home_ned)
    assert np.allclose(geodetic_to_enu(origin, est), 0.0, atol=1e-4)
