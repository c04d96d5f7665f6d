"""Global position <-> the swarm's world frame, by the projection PX4 itself uses.

PX4's EKF puts the origin of its local NED where it first had a position (GPS_GLOBAL_ORIGIN),
and every vehicle has its own. The swarm flies in one world frame whose origin is a latitude
and longitude every agent is configured with (``pose.origin``), with the axes of
companion.frames (x north, y west, z up). The vehicle's EKF origin, seen from that world
origin, is a fixed horizontal offset: world position = local NED in world axes + offset. The
launcher places each PX4 home at its vehicle's start the other way round.

The projection is PX4's own (``map_projection_project`` / ``reproject`` in PX4's lib/geo):
azimuthal equidistant on a sphere of radius 6371 km, so a position we compute from a latitude
agrees with the one PX4 computes, and the two directions are exact inverses at any distance.
The central angle comes from the haversine rather than PX4's acos of a cosine, which loses
precision for points a few metres apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion import frames

EARTH_RADIUS_M = 6371000.0   # PX4 CONSTANTS_RADIUS_OF_EARTH

# PX4 SITL's default home (SIH_LOC_LAT0 / SIH_LOC_LON0 / SIH_LOC_H0), Zurich.
PX4_DEFAULT_HOME = (47.397742, 8.545594, 489.4)


@dataclass(frozen=True)
class LatLon:
    """A latitude and longitude [deg, WGS84]."""

    lat_deg: float
    lon_deg: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"latitude {self.lat_deg!r} deg is not in [-90, 90]")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"longitude {self.lon_deg!r} deg is not in [-180, 180]")


def project(ref: LatLon, point: LatLon) -> tuple[float, float]:
    """``point`` as (north, east) [m] in the azimuthal equidistant plane centred on ``ref``."""
    lat0, lon0 = math.radians(ref.lat_deg), math.radians(ref.lon_deg)
    lat, lon = math.radians(point.lat_deg), math.radians(point.lon_deg)
    d_lon = lon - lon0
    h = math.sin((lat - lat0) / 2.0) ** 2 + math.cos(lat0) * math.cos(lat) * math.sin(d_lon / 2.0) ** 2
    c = 2.0 * math.asin(min(1.0, math.sqrt(h)))          # central angle
    k = c / math.sin(c) if c > 0.0 else 1.0
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(d_lon))
    east = k * math.cos(lat) * math.sin(d_lon)
    return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M


def reproject(ref: LatLon, north_m: float, east_m: float) -> LatLon:
    """The inverse of :func:`project` (PX4 ``map_projection_reproject``)."""
    x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    lat0, lon0 = math.radians(ref.lat_deg), math.radians(ref.lon_deg)
    if c == 0.0:
        return ref
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(lat0) + (x * sin_c * math.cos(lat0)) / c)
    lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return LatLon(math.degrees(lat), (math.degrees(lon) + 180.0) % 360.0 - 180.0)


def world_offset(world_origin: LatLon, ekf_origin: LatLon) -> np.ndarray:
    """Where the vehicle's local NED origin sits in the world frame [m; z is 0: heights stay
    the autopilot's own]."""
    north, east = project(world_origin, ekf_origin)
    return frames.ned_to_world([north, east, 0.0]) + 0.0   # + 0.0: no negative zero


def world_to_latlon(world_origin: LatLon, p_world) -> LatLon:
    """The latitude and longitude of a world position (e.g. a vehicle's home at its start)."""
    north, east, _ = frames.world_to_ned([float(p_world[0]), float(p_world[1]), 0.0])
    return reproject(world_origin, float(north), float(east))


@dataclass(frozen=True)
class GeoOrigin:
    """The swarm origin: latitude, longitude [deg] and altitude AMSL [m] of world (0, 0, 0)."""

    lat_deg: float = PX4_DEFAULT_HOME[0]
    lon_deg: float = PX4_DEFAULT_HOME[1]
    alt_m: float = PX4_DEFAULT_HOME[2]

    def __post_init__(self) -> None:
        for name, value, bound in (("lat_deg", self.lat_deg, 90.0), ("lon_deg", self.lon_deg, 180.0)):
            if not (math.isfinite(value) and -bound <= value <= bound):
                raise ValueError(f"origin {name} must be in [-{bound:g}, {bound:g}], got {value}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"origin alt_m must be finite, got {self.alt_m}")

    @property
    def latlon(self) -> LatLon:
        return LatLon(self.lat_deg, self.lon_deg)

    def world_to_global(self, x_m: float, y_m: float) -> tuple[float, float]:
        """World (x, y) [m] -> (lat, lon) [deg]."""
        p = world_to_latlon(self.latlon, (x_m, y_m))
        return p.lat_deg, p.lon_deg

    def global_to_world(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) [deg] -> world (x, y) [m]."""
        x, y, _ = world_offset(self.latlon, LatLon(lat_deg, lon_deg))
        return float(x), float(y)

    def ned_to_global(self, north_m: float, east_m: float) -> tuple[float, float]:
        """North/east offset [m] -> (lat, lon) [deg]: PX4's MapProjection::reproject."""
        p = reproject(self.latlon, north_m, east_m)
        return p.lat_deg, p.lon_deg

    def global_to_ned(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) [deg] -> north/east offset [m]: PX4's MapProjection::project."""
        return project(self.latlon, LatLon(lat_deg, lon_deg))
