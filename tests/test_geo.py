"""The swarm origin's projection: PX4's azimuthal equidistant pair, exact inverses."""

from __future__ import annotations

import math

import pytest

from companion.geo import EARTH_RADIUS_M, PX4_DEFAULT_HOME, GeoOrigin


@pytest.mark.parametrize("origin", [GeoOrigin(), GeoOrigin(-33.9, 151.2, 10.0), GeoOrigin(78.2, -15.6, 0.0)])
@pytest.mark.parametrize("x, y", [(0.0, 0.0), (3.0, -4.0), (-0.5, 0.25), (250.0, 1200.0), (-20_000.0, 5_000.0)])
def test_a_world_offset_survives_the_round_trip(origin, x, y):
    lat, lon = origin.world_to_global(x, y)
    back = origin.global_to_world(lat, lon)
    assert back == pytest.approx((x, y), abs=1e-6)


def test_world_axes_are_those_of_frames_north_and_west():
    o = GeoOrigin()
    lat, lon = o.world_to_global(10.0, 0.0)    # world x = north
    assert lat > o.lat_deg and lon == pytest.approx(o.lon_deg, abs=1e-12)
    assert math.radians(lat - o.lat_deg) * EARTH_RADIUS_M == pytest.approx(10.0, rel=1e-9)
    lat, lon = o.world_to_global(0.0, -10.0)   # world y = -east
    assert lon > o.lon_deg and lat == pytest.approx(o.lat_deg, abs=1e-8)
    east = math.radians(lon - o.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg))
    assert east == pytest.approx(10.0, rel=1e-6)


def test_the_default_origin_is_px4s_default_home_and_the_stubs():
    from sitl.telemetry import GeoRef

    o, stub = GeoOrigin(), GeoRef()
    assert (o.lat_deg, o.lon_deg, o.alt_m) == PX4_DEFAULT_HOME
    assert (stub.lat0_deg, stub.lon0_deg) == (o.lat_deg, o.lon_deg)
    # Over a room the stub's flat-earth placement and PX4's projection agree far below GPS noise.
    for x, y in ((7.7, -3.7), (-5.0, 5.0)):
        lat, lon, _ = stub.to_global((x, y, 0.0))
        assert o.global_to_world(lat, lon) == pytest.approx((x, y), abs=1e-3)


@pytest.mark.parametrize("lat, lon", [(91.0, 0.0), (0.0, -180.5), (math.nan, 0.0)])
def test_an_origin_off_the_globe_is_refused(lat, lon):
    with pytest.raises(ValueError, match="origin"):
        GeoOrigin(lat, lon)
