"""Flat-earth conversion between the local NED frame and geodetic coordinates.

Good to centimetres within a few kilometres of the origin, which is all a SITL formation needs.
"""

from __future__ import annotations

import math

#: WGS-84 equatorial radius [m], used as a spherical earth.
EARTH_RADIUS_M = 6378137.0


def ned_to_geodetic(
    north_m: float, east_m: float, down_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[float, float, float]:
    """(lat [deg], lon [deg], alt AMSL [m]) of a point in the NED frame anchored at (lat0, lon0, alt0)."""
    lat = lat0_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m - down_m


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[float, float, float]:
    """Inverse of :func:`ned_to_geodetic`."""
    north = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return north, east, alt0_m - alt_m
