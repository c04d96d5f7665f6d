"""Global position <-> the swarm's world frame, by the projection PX4 itself uses.

PX4 turns latitude/longitude into local north/east with an azimuthal equidistant projection
around a reference point (its `lib/geo` MapProjection, Earth radius 6371 km). A swarm shares
one such reference, the *swarm origin*: the world frame's (0, 0), with world x = north and
world y = west (companion/frames.py: N = x, E = -y), in metres from it. Placing a vehicle's
home at a world position is PX4's `reproject` of that offset; reading a global position back
into the world is its `project`. Using PX4's own pair (not a flat-earth shortcut) keeps the
two directions exact inverses of what the autopilot computes, at any distance from the origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion import frames

EARTH_RADIUS_M = 6_371_000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH

# PX4 SITL's default home (SIH_LOC_LAT0 / SIH_LOC_LON0 / SIH_LOC_H0), Zurich.
PX4_DEFAULT_HOME = (47.397742, 8.545594, 489.4)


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

    def world_to_global(self, x_m: float, y_m: float) -> tuple[float, float]:
        """World (x, y) [m] -> (lat, lon) [deg]."""
        north, east, _ = frames.world_to_ned((x_m, y_m, 0.0))
        return self.ned_to_global(float(north), float(east))

    def global_to_world(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) [deg] -> world (x, y) [m]."""
        north, east = self.global_to_ned(lat_deg, lon_deg)
        x, y, _ = frames.ned_to_world((north, east, 0.0))
        return float(x), float(y)

    def ned_to_global(self, north_m: float, east_m: float) -> tuple[float, float]:
        """North/east offset [m] -> (lat, lon) [deg]: PX4's MapProjection::reproject."""
        lat0, lon0 = math.radians(self.lat_deg), math.radians(self.lon_deg)
        x_rad = north_m / EARTH_RADIUS_M
        y_rad = east_m / EARTH_RADIUS_M
        c = math.hypot(x_rad, y_rad)
        if c == 0.0:
            return self.lat_deg, self.lon_deg
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(lat0) + x_rad * sin_c * math.cos(lat0) / c)
        lon = lon0 + math.atan2(y_rad * sin_c,
                                c * math.cos(lat0) * cos_c - x_rad * math.sin(lat0) * sin_c)
        return math.degrees(lat), math.degrees(lon)

    def global_to_ned(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) [deg] -> north/east offset [m]: PX4's MapProjection::project."""
        lat0, lon0 = math.radians(self.lat_deg), math.radians(self.lon_deg)
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        cos_d_lon = math.cos(lon - lon0)
        arg = max(-1.0, min(1.0, math.sin(lat0) * math.sin(lat)
                            + math.cos(lat0) * math.cos(lat) * cos_d_lon))
        c = math.acos(arg)
        k = c / math.sin(c) if c != 0.0 else 1.0
        north = (k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cos_d_lon)
                 * EARTH_RADIUS_M)
        east = k * math.cos(lat) * math.sin(lon - lon0) * EARTH_RADIUS_M
        return north, east
