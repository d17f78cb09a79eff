"""Geodetic <-> local NED, as PX4's ``MapProjection`` (azimuthal equidistant about an origin).

For an origin (lat0, lon0) and a point (lat, lon), with R = 6 371 000 m and
``c = acos(sin lat0 sin lat + cos lat0 cos lat cos(lon - lon0))``, ``k = c / sin c``:

    x (north) = k R (cos lat0 sin lat - sin lat0 cos lat cos(lon - lon0))
    y (east)  = k R cos lat sin(lon - lon0)
    z (down)  = alt0 - alt

The inverse is the standard azimuthal-equidistant reprojection. Distances from the origin are
exact along great circles, which is why PX4 uses it for its local frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH


@dataclass(frozen=True)
class MapProjection:
    """Azimuthal equidistant projection about ``(lat0_deg, lon0_deg, alt0_m)`` (NED)."""

    lat0_deg: float
    lon0_deg: float
    alt0_m: float = 0.0

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat0_deg <= 90.0 and -180.0 <= self.lon0_deg <= 180.0):
            raise ValueError(f"origin out of range: {self.lat0_deg}, {self.lon0_deg}")

    @property
    def _ref(self) -> tuple[float, float, float, float]:
        lat0 = math.radians(self.lat0_deg)
        return math.sin(lat0), math.cos(lat0), lat0, math.radians(self.lon0_deg)

    def project(self, lat_deg: float, lon_deg: float, alt_m: float | None = None) -> tuple:
        """(lat, lon[, alt]) -> (x north, y east[, z down]) in metres."""
        sin0, cos0, _, lon0 = self._ref
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_dlon = math.cos(lon - lon0)
        arg = max(-1.0, min(1.0, sin0 * sin_lat + cos0 * cos_lat * cos_dlon))
        c = math.acos(arg)
        k = c / math.sin(c) if abs(c) > 0.0 else 1.0
        x = k * (cos0 * sin_lat - sin0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
        y = k * cos_lat * math.sin(lon - lon0) * EARTH_RADIUS_M
        if alt_m is None:
            return x, y
        return x, y, self.alt0_m - alt_m

    def reproject(self, x: float, y: float, z: float | None = None) -> tuple:
        """(x north, y east[, z down]) in metres -> (lat, lon[, alt]) in degrees / metres."""
        sin0, cos0, lat0, lon0 = self._ref
        xr = x / EARTH_RADIUS_M
        yr = y / EARTH_RADIUS_M
        c = math.hypot(xr, yr)
        if abs(c) > 0.0:
            sin_c, cos_c = math.sin(c), math.cos(c)
            lat = math.asin(cos_c * sin0 + (xr * sin_c * cos0) / c)
            lon = lon0 + math.atan2(yr * sin_c, c * cos0 * cos_c - xr * sin0 * sin_c)
        else:
            lat, lon = lat0, lon0
        lat_deg, lon_deg = math.degrees(lat), math.degrees(lon)
        if z is None:
            return lat_deg, lon_deg
        return lat_deg, lon_deg, self.alt0_m - z
