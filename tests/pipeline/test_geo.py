"""pipeline.geo: distances, the paper's swapped distance, and positions recovered from its table."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pipeline import geo
from common.errors import UserError
from tests.helpers import PAPER_DIR, REAL_DIR, requires_real

R = 3958.8


def paper_table() -> tuple[list[int], np.ndarray]:
    df = pd.read_csv(PAPER_DIR / "distance_miles_20_zones.csv", index_col=0)
    return [int(c) for c in df.columns], df.to_numpy(dtype=float)


@pytest.fixture(scope="module")
def recovery() -> geo.Recovery:
    ids, D = paper_table()
    return geo.recover_paper_positions(D, ids)


# ------------------------------------------------------------------------ haversine
def test_haversine_known_answers():
    one_degree = R * math.pi / 180  # 69.0940 mi
    assert geo.haversine_miles(0, 0, 0, 1) == pytest.approx(69.0940, abs=1e-4)
    assert geo.haversine_miles(0, 0, 1, 0) == pytest.approx(one_degree, rel=1e-12)
    assert geo.haversine_miles(0, 0, 90, 0) == pytest.approx(R * math.pi / 2, rel=1e-12)
    assert geo.haversine_miles(0, 0, 0, 180) == pytest.approx(R * math.pi, rel=1e-12)  # antipodes
    # Along a parallel at 60 N the chord shrinks with cos(latitude): 2 R asin(cos 60 sin 0.5 deg).
    expected = 2 * R * math.asin(math.cos(math.radians(60)) * math.sin(math.radians(0.5)))
    assert geo.haversine_miles(60, 10, 60, 11) == pytest.approx(expected, rel=1e-12)
    assert geo.haversine_miles(40.75, -73.98, 40.75, -73.98) == 0.0


def test_haversine_broadcasts_and_is_symmetric():
    lat = np.array([40.70, 40.75, 40.80])
    lon = np.array([-74.01, -73.98, -73.95])
    D = geo.haversine_miles(lat[:, None], lon[:, None], lat[None, :], lon[None, :])
    assert D.shape == (3, 3)
    np.testing.assert_allclose(D, D.T, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.diag(D), 0.0)
    np.testing.assert_allclose(geo.distance_matrix_miles(lat, lon), D)


def test_paper_distance_swaps_latitude_and_longitude():
    # Same longitude, 1 degree of latitude apart at -74: the swap treats -74 as a latitude and
    # the latitude difference as a longitude difference, so it shrinks by cos(74 deg).
    lat = np.array([40.0, 41.0])
    lon = np.array([-74.0, -74.0])
    expected = 2 * R * math.asin(math.cos(math.radians(74)) * math.sin(math.radians(0.5)))
    assert geo.paper_distance_miles(lat, lon)[0, 1] == pytest.approx(expected, rel=1e-12)
    assert geo.distance_matrix_miles(lat, lon)[0, 1] == pytest.approx(R * math.pi / 180, rel=1e-12)
    # Same latitude, 1 degree of longitude apart: the swap gives a full meridian degree.
    lat = np.array([40.75, 40.75])
    lon = np.array([-74.0, -73.0])
    assert geo.paper_distance_miles(lat, lon)[0, 1] == pytest.approx(R * math.pi / 180, rel=1e-12)
    assert geo.distance_matrix_miles(lat, lon)[0, 1] < 0.76 * R * math.pi / 180


# ------------------------------------------------------------------------ embedding
def test_embedding_of_exact_planar_distances_is_exact():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-2, 2, (12, 2))
    D = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1))
    coords, residual = geo.embed_distance_table(D)
    assert residual < 1e-8
    E = np.sqrt(((coords[:, None] - coords[None]) ** 2).sum(-1))
    np.testing.assert_allclose(E, D, atol=1e-8)
    np.testing.assert_allclose(coords.mean(axis=0), 0.0, atol=1e-12)


def test_paper_table_is_planar_to_its_rounding():
    _, D = paper_table()
    _, residual = geo.embed_distance_table(D)
    # Entries are rounded to 0.01 mi: a planar fit can do no better than about 0.005.
    assert 0.004 < residual < 0.0065


@pytest.mark.parametrize(
    "bad",
    [np.zeros((2, 3)), np.array([[0, 1, 2], [1, 0, 1], [2, 1.5, 0]]), np.array([[1.0, 1, 1], [1, 0, 1], [1, 1, 0]]),
     np.array([[0, -1, 1], [-1, 0, 1], [1, 1, 0.0]])],
)
def test_embedding_rejects_bad_tables(bad):
    with pytest.raises(UserError, match="distance table"):
        geo.embed_distance_table(bad)


# ----------------------------------------------------------------------- recovery
def test_recovered_positions_reproduce_the_table(recovery):
    ids, D = paper_table()
    assert recovery.ids == ids
    assert recovery.table_residual_mi < 0.0065
    E = geo.paper_distance_miles(recovery.lat, recovery.lon)
    assert np.abs(E - D).max() == pytest.approx(recovery.table_residual_mi)


def _east_north(rec: geo.Recovery) -> np.ndarray:
    lat0, lon0 = geo.MIDTOWN
    return np.c_[
        R * np.radians(rec.lon - lon0) * math.cos(math.radians(lat0)),
        R * np.radians(rec.lat - lat0),
    ]


def idx(ids: list[int], group) -> list[int]:
    return [ids.index(z) for z in group]


def test_recovered_orientation_follows_the_documented_geography(recovery):
    en = _east_north(recovery)
    ids = recovery.ids
    assert geo.principal_axis_bearing_deg(en) == pytest.approx(geo.MANHATTAN_AXIS_BEARING_DEG, abs=1e-6)
    north = geo.along_axis_miles(en[idx(ids, geo.UPPER_EAST_SIDE + geo.UPPER_WEST_SIDE)]).mean()
    south = geo.along_axis_miles(en[idx(ids, geo.SOUTH_END)]).mean()
    assert north - south > 2.0  # Union Square to the Upper East/West Side: a few miles
    uws = geo.across_axis_miles(en[idx(ids, geo.UPPER_WEST_SIDE)]).mean()
    ues = geo.across_axis_miles(en[idx(ids, geo.UPPER_EAST_SIDE)]).mean()
    assert uws < ues - 0.5  # Central Park lies between them
    # Landmark zones are placed near their landmarks (within a zone's size).
    for z, (lat, lon) in geo.LANDMARKS.items():
        k = ids.index(z)
        assert geo.haversine_miles(recovery.lat[k], recovery.lon[k], lat, lon) < 0.5


def test_recovery_is_idempotent_and_ignores_the_embedding_mirror(recovery):
    """Recovering from the distances of the recovered positions gives them back."""
    D = geo.paper_distance_miles(recovery.lat, recovery.lon)
    again = geo.recover_paper_positions(D, recovery.ids)
    err = geo.haversine_miles(again.lat, again.lon, recovery.lat, recovery.lon)
    assert err.max() < 0.005
    # A mirrored embedding orients to the same picture.
    frame = geo.PaperFrame(*geo.MIDTOWN)
    coords, _ = geo.embed_distance_table(D)
    a = geo.orient_embedding(coords, recovery.ids, frame)
    b = geo.orient_embedding(coords * np.array([-1.0, 1.0]), recovery.ids, frame)
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_recovery_needs_the_orientation_zones():
    ids, D = paper_table()
    keep = [k for k, z in enumerate(ids) if z not in geo.UPPER_WEST_SIDE]
    with pytest.raises(UserError, match="missing"):
        geo.recover_paper_positions(D[np.ix_(keep, keep)], [ids[k] for k in keep])
    with pytest.raises(UserError, match="distinct"):
        geo.recover_paper_positions(D, ids[:-1] + [ids[0]])


# ---------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def official_centroids():
    import geopandas as gpd

    zones = gpd.read_file(REAL_DIR / "taxi_zones" / "taxi_zones.shp").dissolve("LocationID")
    cent = zones.geometry.centroid.to_crs("EPSG:4326")  # centroids in EPSG:2263, then lat/lon
    ids, _ = paper_table()
    return np.array([cent.loc[z].y for z in ids]), np.array([cent.loc[z].x for z in ids])


@requires_real
@pytest.mark.realdata
def test_swapped_haversine_of_official_centroids_is_the_paper_table(official_centroids):
    lat, lon = official_centroids
    _, D = paper_table()
    assert np.abs(geo.paper_distance_miles(lat, lon) - D).max() <= 0.005
    # ... and the correct distances are far from it (the paper's error is real).
    assert np.abs(geo.distance_matrix_miles(lat, lon) - D).max() > 1.0


@requires_real
@pytest.mark.realdata
def test_recovered_positions_are_near_the_official_centroids(recovery, official_centroids):
    lat, lon = official_centroids
    err = geo.haversine_miles(recovery.lat, recovery.lon, lat, lon)
    # Measured: mean 0.21 mi, max 0.45 mi (the orientation from public geography is approximate).
    assert err.mean() < 0.3
    assert err.max() < 0.6
