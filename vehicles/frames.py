"""Frames: the only module of the ground station that knows NED.

Conventions
-----------
* Mission frame: ENU (x east, y north, z up) at the mission's geodetic origin, metres; ENU yaw
  ψ_enu = 0 along +x (east), counter-clockwise positive.
* Vehicle frame: each autopilot's local NED frame (x north, y east, z down) whose origin is the
  vehicle's own ``GPS_GLOBAL_ORIGIN`` (PX4/ArduPilot: where the EKF was initialised, normally its
  home); NED yaw ψ_ned = 0 along north, clockwise positive.

ENU <-> NED swaps the horizontal axes and flips z: (e, n, u) = (y_ned, x_ned, −z_ned), for
positions, velocities and accelerations alike; yaw: ψ_ned = π/2 − ψ_enu (and back the same way),
so yaw *rates* change sign: ψ̇_ned = −ψ̇_enu (a constant heading offset between two frames does
not change a rate).

Two tangent planes at different geodetic points differ by a translation *and* a small rotation.
:class:`LocalFrame` maps a vehicle's local frame to the mission frame exactly, through ECEF:

    p_m = R_m · (R_vᵀ · p_v) + t,   t = R_m · (ecef(o_v) − ecef(o_m)),

where R_x is the ECEF -> ENU rotation at origin x, p_v the vehicle-ENU point (its NED point with
axes swapped) and o_v, o_m the vehicle and mission origins (WGS-84 geodetic -> ECEF -> ENU). So
vehicles with different homes fly one shared world frame. Altitudes: the mission origin and the
vehicles' origins must be on the same vertical datum (MAVLink reports AMSL).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

# WGS-84 ellipsoid
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_EP2 = (WGS84_A**2 - WGS84_B**2) / WGS84_B**2


class GeodeticLike(Protocol):
    """Anything with ``lat``/``lon`` (degrees) and ``alt`` (metres)."""

    lat: float
    lon: float
    alt: float


@dataclass(frozen=True)
class Geodetic:
    """A WGS-84 geodetic point: latitude, longitude (degrees), altitude (metres)."""

    lat: float
    lon: float
    alt: float

    @classmethod
    def of(cls, point: GeodeticLike) -> Geodetic:
        return cls(float(point.lat), float(point.lon), float(point.alt))


# --------------------------------------------------------------------------------------------
# ENU <-> NED (axes only)
# --------------------------------------------------------------------------------------------

def wrap_pi(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (or array of angles) to [−π, π)."""
    wrapped = (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


_SWAP = np.array([1.0, 1.0, -1.0])


def enu_to_ned(vec: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """(e, n, u) -> (n, e, −u); works on (3,) or (K, 3) arrays (positions, velocities, accels)."""
    v = np.asarray(vec, dtype=float)
    return v[..., [1, 0, 2]] * _SWAP


def ned_to_enu(vec: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """(n, e, d) -> (e, n, −d); the same swap as :func:`enu_to_ned` (it is an involution)."""
    v = np.asarray(vec, dtype=float)
    return v[..., [1, 0, 2]] * _SWAP


def yaw_enu_to_ned(yaw_enu: float | np.ndarray) -> float | np.ndarray:
    """ψ_ned = π/2 − ψ_enu, wrapped to [−π, π)."""
    return wrap_pi(np.pi / 2.0 - np.asarray(yaw_enu, dtype=float))


def yaw_ned_to_enu(yaw_ned: float | np.ndarray) -> float | np.ndarray:
    """ψ_enu = π/2 − ψ_ned, wrapped to [−π, π)."""
    return wrap_pi(np.pi / 2.0 - np.asarray(yaw_ned, dtype=float))


def yaw_rate_enu_to_ned(rate_enu: float | np.ndarray) -> float | np.ndarray:
    """ψ̇_ned = −ψ̇_enu (counter-clockwise positive -> clockwise positive)."""
    out = -np.asarray(rate_enu, dtype=float)
    return float(out) if out.ndim == 0 else out


# --------------------------------------------------------------------------------------------
# Geodetic <-> ECEF <-> ENU
# --------------------------------------------------------------------------------------------

def geodetic_to_ecef(lat: float, lon: float, alt: float) -> np.ndarray:
    """WGS-84 geodetic (deg, deg, m) -> ECEF (m): N = a/√(1 − e² sin²φ),
    x = (N + h) cos φ cos λ, y = (N + h) cos φ sin λ, z = (N(1 − e²) + h) sin φ."""
    phi, lam = math.radians(lat), math.radians(lon)
    s, c = math.sin(phi), math.cos(phi)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
    return np.array([
        (n + alt) * c * math.cos(lam),
        (n + alt) * c * math.sin(lam),
        (n * (1.0 - WGS84_E2) + alt) * s,
    ])


def ecef_to_geodetic(xyz: np.ndarray) -> Geodetic:
    """ECEF (m) -> WGS-84 geodetic, Bowring's start plus Newton refinement (sub-mm)."""
    x, y, z = (float(c) for c in xyz)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    theta = math.atan2(z * WGS84_A, p * WGS84_B)
    lat = math.atan2(z + WGS84_EP2 * WGS84_B * math.sin(theta) ** 3,
                     p - WGS84_E2 * WGS84_A * math.cos(theta) ** 3)
    for _ in range(3):
        s = math.sin(lat)
        n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
        alt = p / math.cos(lat) - n if abs(math.cos(lat)) > 1e-9 else abs(z) - WGS84_B
        lat = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    s = math.sin(lat)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
    alt = p / math.cos(lat) - n if abs(math.cos(lat)) > 1e-9 else abs(z) - WGS84_B
    return Geodetic(math.degrees(lat), math.degrees(lon), alt)


def ecef_to_enu_rotation(lat: float, lon: float) -> np.ndarray:
    """R such that enu = R · (ecef − ecef_origin) at the origin (lat, lon) in degrees."""
    phi, lam = math.radians(lat), math.radians(lon)
    sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
    return np.array([
        [-sl, cl, 0.0],
        [-sp * cl, -sp * sl, cp],
        [cp * cl, cp * sl, sp],
    ])


def geodetic_to_enu(origin: GeodeticLike, point: GeodeticLike) -> np.ndarray:
    """ENU (m) of a geodetic ``point`` in the tangent frame at ``origin``."""
    o = Geodetic.of(origin)
    p = Geodetic.of(point)
    d = geodetic_to_ecef(p.lat, p.lon, p.alt) - geodetic_to_ecef(o.lat, o.lon, o.alt)
    return ecef_to_enu_rotation(o.lat, o.lon) @ d


def enu_to_geodetic(origin: GeodeticLike, enu: np.ndarray | tuple[float, float, float]
                    ) -> Geodetic:
    """Geodetic point at ENU offset ``enu`` (m) from ``origin`` (inverse of geodetic_to_enu)."""
    o = Geodetic.of(origin)
    r = ecef_to_enu_rotation(o.lat, o.lon)
    ecef = geodetic_to_ecef(o.lat, o.lon, o.alt) + r.T @ np.asarray(enu, dtype=float)
    return ecef_to_geodetic(ecef)


# --------------------------------------------------------------------------------------------
# A vehicle's local NED frame seen from the mission ENU frame
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LocalFrame:
    """Maps a vehicle's local NED frame (origin ``vehicle_origin``) to the mission ENU frame.

    ``rotation`` R = R_m R_vᵀ (vehicle-ENU -> mission-ENU) and ``offset`` t (the vehicle origin
    in mission ENU); see the module docstring. ``heading_offset`` = atan2(R₁₀, R₀₀) is the
    (tiny) rotation of the vehicle's north relative to the mission's about the up axis.
    """

    mission_origin: Geodetic
    vehicle_origin: Geodetic
    rotation: np.ndarray
    offset: np.ndarray
    heading_offset: float

    @classmethod
    def between(cls, mission_origin: GeodeticLike, vehicle_origin: GeodeticLike) -> LocalFrame:
        mo, vo = Geodetic.of(mission_origin), Geodetic.of(vehicle_origin)
        r_m = ecef_to_enu_rotation(mo.lat, mo.lon)
        r_v = ecef_to_enu_rotation(vo.lat, vo.lon)
        rot = r_m @ r_v.T
        offset = geodetic_to_enu(mo, vo)
        return cls(mo, vo, rot, offset, float(math.atan2(rot[1, 0], rot[0, 0])))

    @classmethod
    def identity(cls, origin: GeodeticLike) -> LocalFrame:
        """The vehicle's origin is the mission origin."""
        return cls.between(origin, origin)

    # vehicle NED -> mission ENU
    def position_to_mission(self, p_ned: np.ndarray) -> np.ndarray:
        """p_m = R · swap(p_ned) + t for (3,) or (K, 3)."""
        return ned_to_enu(p_ned) @ self.rotation.T + self.offset

    def vector_to_mission(self, v_ned: np.ndarray) -> np.ndarray:
        """Velocities / accelerations: v_m = R · swap(v_ned)."""
        return ned_to_enu(v_ned) @ self.rotation.T

    def yaw_to_mission(self, yaw_ned: float | np.ndarray) -> float | np.ndarray:
        """ψ_m = (π/2 − ψ_ned) + heading_offset."""
        return wrap_pi(np.asarray(yaw_ned_to_enu(yaw_ned)) + self.heading_offset)

    # mission ENU -> vehicle NED
    def position_to_vehicle(self, p_enu: np.ndarray) -> np.ndarray:
        """p_ned = swap(Rᵀ · (p_m − t))."""
        return enu_to_ned((np.asarray(p_enu, dtype=float) - self.offset) @ self.rotation)

    def vector_to_vehicle(self, v_enu: np.ndarray) -> np.ndarray:
        return enu_to_ned(np.asarray(v_enu, dtype=float) @ self.rotation)

    def yaw_to_vehicle(self, yaw_enu: float | np.ndarray) -> float | np.ndarray:
        return yaw_enu_to_ned(np.asarray(yaw_enu, dtype=float) - self.heading_offset)

    def yaw_rate_to_vehicle(self, rate_enu: float | np.ndarray) -> float | np.ndarray:
        """ψ̇_ned = −ψ̇_m (the heading offset is constant)."""
        return yaw_rate_enu_to_ned(rate_enu)

    def rows_to_vehicle(self, enu: np.ndarray) -> np.ndarray:
        """Setpoint rows in the mission frame -> the vehicle's local NED rows.

        ``enu`` is (K, 10) ``[p(3) v(3) a(3) ψ]`` or (K, 11) ``[p(3) v(3) a(3) ψ ψ̇]``; the
        result has the same shape (positions through :meth:`position_to_vehicle`, velocities
        and accelerations through :meth:`vector_to_vehicle`, ψ and ψ̇ as above).
        """
        rows = np.asarray(enu, dtype=float)
        if rows.ndim != 2 or rows.shape[1] not in (10, 11):
            raise ValueError(f"setpoint rows must be (K, 10) or (K, 11), not {rows.shape}")
        ned = np.empty_like(rows)
        ned[:, 0:3] = self.position_to_vehicle(rows[:, 0:3])
        ned[:, 3:6] = self.vector_to_vehicle(rows[:, 3:6])
        ned[:, 6:9] = self.vector_to_vehicle(rows[:, 6:9])
        ned[:, 9] = self.yaw_to_vehicle(rows[:, 9])
        if rows.shape[1] == 11:
            ned[:, 10] = self.yaw_rate_to_vehicle(rows[:, 10])
        return ned


def origin_from_home(home: GeodeticLike, home_local_ned: np.ndarray) -> Geodetic:
    """Local origin from ``HOME_POSITION`` (home geodetic and home in local NED) when the
    vehicle does not report ``GPS_GLOBAL_ORIGIN``: origin = home − local offset, taken in the
    tangent plane at home (mm-exact for offsets of tens of metres).
    """
    h = Geodetic.of(home)
    r = ecef_to_enu_rotation(h.lat, h.lon)
    ecef = geodetic_to_ecef(h.lat, h.lon, h.alt) - r.T @ ned_to_enu(home_local_ned)
    return ecef_to_geodetic(ecef)


# --------------------------------------------------------------------------------------------
# The mission workspace as a geofence (contract K3)
# --------------------------------------------------------------------------------------------

def box_corners_geodetic(origin: GeodeticLike, lo: np.ndarray | tuple[float, float, float],
                         hi: np.ndarray | tuple[float, float, float]) -> list[Geodetic]:
    """The four horizontal corners of the ENU box ``[lo, hi]`` (metres from ``origin``) as
    geodetic points, counter-clockwise from (lo.x, lo.y), at the origin's height (a polygon
    fence is horizontal: the autopilots ignore the vertices' altitude)."""
    lo_a = np.asarray(lo, dtype=float)
    hi_a = np.asarray(hi, dtype=float)
    if lo_a.shape != (3,) or hi_a.shape != (3,) or not (np.all(np.isfinite(lo_a))
                                                        and np.all(np.isfinite(hi_a))):
        raise ValueError("the box needs finite 3-D corners")
    if not (hi_a[0] > lo_a[0] and hi_a[1] > lo_a[1]):
        raise ValueError(f"the box {list(lo_a)}..{list(hi_a)} has no horizontal extent")
    corners = [(lo_a[0], lo_a[1]), (hi_a[0], lo_a[1]), (hi_a[0], hi_a[1]), (lo_a[0], hi_a[1])]
    return [enu_to_geodetic(origin, (x, y, 0.0)) for x, y in corners]


def height_above(origin: GeodeticLike, z_enu: float, point: GeodeticLike) -> float:
    """How far the mission-frame height ``z_enu`` (m above ``origin``'s tangent plane) is
    above the geodetic ``point`` (e.g. a vehicle's home), measured along the mission's up."""
    return float(z_enu - geodetic_to_enu(origin, point)[2])
