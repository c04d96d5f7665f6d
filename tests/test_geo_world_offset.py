"""companion.geo: PX4's azimuthal equidistant projection, and the world offset."""

import math

import numpy as np
import pytest

from companion.geo import EARTH_RADIUS_M, LatLon, project, reproject, world_offset, world_to_latlon

ZURICH = LatLon(47.397742, 8.545594)   # PX4 SITL's default home, the stub's georeference


def px4_project(ref: LatLon, p: LatLon) -> tuple[float, float]:
    """PX4 lib/geo map_projection_project as written there (acos of the cosine)."""
    lat0, lon0, lat, lon = map(math.radians, (ref.lat_deg, ref.lon_deg, p.lat_deg, p.lon_deg))
    cos_d_lon = math.cos(lon - lon0)
    arg = max(-1.0, min(1.0, math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cos_d_lon))
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 0 else 1.0
    x = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cos_d_lon) * EARTH_RADIUS_M
    y = k * math.cos(lat) * math.sin(lon - lon0) * EARTH_RADIUS_M
    return x, y


def test_the_origin_projects_to_zero():
    assert project(ZURICH, ZURICH) == (0.0, 0.0)
    assert np.array_equal(world_offset(ZURICH, ZURICH), np.zeros(3))


def test_north_along_the_meridian_is_the_arc_length():
    d = 100.0
    north, east = project(ZURICH, LatLon(ZURICH.lat_deg + math.degrees(d / EARTH_RADIUS_M), ZURICH.lon_deg))
    assert north == pytest.approx(d, abs=1e-6)
    assert east == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("north,east", [(100.0, 0.0), (0.0, 100.0), (-70.7, 70.7), (3.0, -4.0), (0.001, 0.002)])
def test_reproject_inverts_project_to_a_millimetre(north, east):
    p = reproject(ZURICH, north, east)
    n2, e2 = project(ZURICH, p)
    assert (n2, e2) == pytest.approx((north, east), abs=1e-3)
    # the distance from the centre is the great-circle distance (equidistant)
    assert math.hypot(n2, e2) == pytest.approx(math.hypot(north, east), abs=1e-3)


@pytest.mark.parametrize("north,east", [(100.0, 0.0), (0.0, -100.0), (60.0, 80.0), (5.0, 1.0)])
def test_agrees_with_px4s_formula_to_a_millimetre(north, east):
    p = reproject(ZURICH, north, east)
    assert project(ZURICH, p) == pytest.approx(px4_project(ZURICH, p), abs=1e-3)


def test_world_offset_is_in_world_axes():
    """World x is north, y is west (companion.frames): an EKF origin 10 m east of the world
    origin sits at world y = -10."""
    east_10 = reproject(ZURICH, 0.0, 10.0)
    assert world_offset(ZURICH, east_10) == pytest.approx([0.0, -10.0, 0.0], abs=1e-6)
    north_5 = reproject(ZURICH, 5.0, 0.0)
    assert world_offset(ZURICH, north_5) == pytest.approx([5.0, 0.0, 0.0], abs=1e-6)


def test_world_to_latlon_is_where_the_offset_comes_back():
    for start in ([2.0, -3.0], [0.0, 0.0], [-40.0, 25.5]):
        home = world_to_latlon(ZURICH, start)
        assert world_offset(ZURICH, home)[:2] == pytest.approx(start, abs=1e-3)


@pytest.mark.parametrize("lat,lon", [(91.0, 0.0), (0.0, 181.0), (math.nan, 0.0), (0.0, math.inf)])
def test_latlon_refuses_what_is_no_place(lat, lon):
    with pytest.raises(ValueError):
        LatLon(lat, lon)
