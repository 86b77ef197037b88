"""The ground floor of a route: the aerodromes' floors within their radius, sea level (or lower) elsewhere."""

import dataclasses

import numpy as np
import pytest
import torch

from pipeline.airports import Airport
from pipeline.forecast.ground import GroundFloor
from pipeline.gail.toyworld import toy_route
from pipeline.geo import GEOD

ROUTE = toy_route()  # origin "any", destination at 600 m
DEST = ROUTE.destination
ORIGIN = Airport("TOYO", "toy origin", DEST.lat_deg + 0.2, DEST.lon_deg + 1.8, 900.0)


def _at_distance(lon, lat, az_deg, dist_m):
    lo, la, _ = GEOD.fwd(np.full(len(dist_m), lon), np.full(len(dist_m), lat), np.full(len(dist_m), az_deg), dist_m)
    return np.asarray(lo), np.asarray(la)


def test_a_route_without_an_origin_has_the_destination_and_sea_level():
    g = GroundFloor.for_route(ROUTE)
    assert g.aerodromes == () and g.base_m == 0.0 and g.radius_m == 30_000.0
    assert g.destination_lon_lat == (DEST.lon_deg, DEST.lat_deg) and g.destination_elevation_m == 600.0
    lon, lat = _at_distance(DEST.lon_deg, DEST.lat_deg, 90.0, np.array([0.0, 29_000.0, 31_000.0, 100_000.0]))
    np.testing.assert_array_equal(g.at(lon, lat), [600.0, 600.0, 0.0, 0.0])
    # the destination's floor per point (a forecast QNH) or one value; never below sea level
    np.testing.assert_array_equal(g.at(lon, lat, np.array([480.0, 620.0, 620.0, 620.0])), [480.0, 620.0, 0.0, 0.0])
    np.testing.assert_array_equal(g.at(lon, lat, -30.0), [0.0, 0.0, 0.0, 0.0])
    assert g.at(lon[0], lat[0]).shape == ()
    assert GroundFloor.for_route(ROUTE, radius_m=40_000.0).at(lon[2], lat[2]) == 600.0


def test_the_origin_holds_its_field_elevation_within_the_radius():
    route = dataclasses.replace(ROUTE, origin=ORIGIN)
    g = GroundFloor.for_route(route)
    assert g.aerodromes == ((ORIGIN.lon_deg, ORIGIN.lat_deg, 900.0),) and g.base_m == 0.0
    lon, lat = _at_distance(ORIGIN.lon_deg, ORIGIN.lat_deg, 0.0, np.array([0.0, 29_500.0, 30_500.0]))
    np.testing.assert_array_equal(g.at(lon, lat), [900.0, 900.0, 0.0])
    # a low destination floor does not lower the origin's, nor does the origin touch the destination's
    np.testing.assert_array_equal(g.at(lon, lat, 100.0), [900.0, 900.0, 0.0])
    assert g.at(DEST.lon_deg, DEST.lat_deg) == 600.0


def test_an_aerodrome_below_sea_level_lowers_the_floor_elsewhere():
    low = Airport("TOYL", "low origin", DEST.lat_deg, DEST.lon_deg + 1.0, -20.0)
    g = GroundFloor.for_route(dataclasses.replace(ROUTE, origin=low))
    assert g.base_m == -20.0
    lon, lat = _at_distance(DEST.lon_deg, DEST.lat_deg, 270.0, np.array([50_000.0]))
    assert g.at(lon, lat)[0] == -20.0 and g.at(low.lon_deg, low.lat_deg) == -20.0
    below = dataclasses.replace(ROUTE, destination=dataclasses.replace(DEST, elevation_m=-5.0))
    assert GroundFloor.for_route(below).base_m == -5.0


def test_the_torch_floor_is_the_numpy_floor():
    g = GroundFloor.for_route(dataclasses.replace(ROUTE, origin=ORIGIN))
    rng = np.random.default_rng(0)
    lon = rng.uniform(DEST.lon_deg - 0.5, ORIGIN.lon_deg + 0.5, 500)
    lat = rng.uniform(DEST.lat_deg - 0.5, ORIGIN.lat_deg + 0.5, 500)
    floor = rng.uniform(400.0, 700.0, 500)
    want = g.at(lon, lat, floor)
    assert {0.0, 900.0} <= set(want) and ((want >= 400.0) & (want <= 700.0)).any()  # every zone is sampled
    t = (torch.as_tensor(a, dtype=torch.float64) for a in (lon, lat, floor))
    np.testing.assert_array_equal(g.at_torch(*t).numpy(), want)
    np.testing.assert_array_equal(g.at_torch(torch.as_tensor(lon), torch.as_tensor(lat)).numpy(), g.at(lon, lat))


def test_the_zone_terms_test_the_great_circle_distance_of_each_zone():
    from pipeline.geo import haversine_m

    g = GroundFloor.for_route(dataclasses.replace(ROUTE, origin=ORIGIN))
    rng = np.random.default_rng(1)
    lon = rng.uniform(DEST.lon_deg - 0.6, ORIGIN.lon_deg + 0.6, 2000)
    lat = rng.uniform(DEST.lat_deg - 0.6, ORIGIN.lat_deg + 0.6, 2000)
    terms = g.zone_terms(lon, lat)
    assert terms.shape == (2, 2000)
    for radius in (30_000.0, 60_000.0):
        want = np.stack([haversine_m(lon, lat, z_lon, z_lat) <= radius
                         for z_lon, z_lat in (g.destination_lon_lat, ORIGIN_LON_LAT)])
        assert want[0].any() and want[1].any() and not want.all()
        np.testing.assert_array_equal(g.within_terms(terms, radius), want)
    assert not g.within_terms(g.zone_terms(np.nan, lat[:3]), 30_000.0).any()


ORIGIN_LON_LAT = (ORIGIN.lon_deg, ORIGIN.lat_deg)


def test_a_radius_must_be_positive():
    with pytest.raises(ValueError, match="radius_m"):
        GroundFloor.for_route(ROUTE, radius_m=0.0)


def test_within_m_is_the_haversine_test_with_or_without_points_in_the_latitude_band():
    import torch

    from pipeline.geo import haversine_m, within_m

    rng = np.random.default_rng(3)
    lon0, lat0, radius = -3.56, 40.47, 30_000.0
    band = np.degrees(radius / 6_371_008.8)
    for lat in (rng.uniform(41.0, 42.0, 500),  # all outside the band: no distance computed
                rng.uniform(lat0 - 2 * band, lat0 + 2 * band, 500),  # across it, in and out of the radius
                np.full(3, lat0 + band), np.array([np.nan, lat0, lat0])):
        lon = rng.uniform(lon0 - 1.0, lon0 + 1.0, len(lat))
        t_lon, t_lat = torch.tensor(lon, dtype=torch.float64), torch.tensor(lat, dtype=torch.float64)
        want = haversine_m(t_lon, t_lat, torch.full_like(t_lon, lon0), torch.full_like(t_lat, lat0)) <= radius
        got = within_m(t_lon, t_lat, lon0, lat0, radius)
        assert torch.equal(got, want)
    t_lon = torch.tensor([lon0, lon0, lon0 + 0.1], dtype=torch.float64)  # the last 8.5 km east
    assert within_m(t_lon, t_lat, lon0, lat0, radius).tolist() == [False, True, True]
