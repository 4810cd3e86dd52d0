"""Zones stage: centroids, dissolving duplicate IDs, the connected network, bad zone files."""

from __future__ import annotations

import zipfile

import geopandas as gpd
import numpy as np
import pytest
from shapely.geometry import box

from common.contracts.fits import DISTANCE_COLUMNS
from common.errors import UserError
from pipeline.geo import haversine_miles, paper_distance_miles
from pipeline.zones import build, distance_table
from tests.helpers import requires_real
from tests.realdata import LOOKUP, SHAPEFILE, shapefile_zip
from tests.tlcfixtures import write_lookup

FT = 5280.0  # feet per mile


def write_zones(tmp_path, features, crs="EPSG:2263"):
    """Write (LocationID, geometry) features as a zipped shapefile."""
    gdf = gpd.GeoDataFrame({"LocationID": [f[0] for f in features]}, geometry=[f[1] for f in features], crs=crs)
    shp = tmp_path / "z" / "taxi_zones.shp"
    shp.parent.mkdir(exist_ok=True)
    gdf.to_file(shp)
    out = tmp_path / "zones.zip"
    with zipfile.ZipFile(out, "w") as z:
        for p in sorted(shp.parent.iterdir()):
            z.write(p, p.name)
    return out


def test_components_centroids_and_duplicates(tmp_path):
    x0, y0 = 985000.0, 210000.0  # Midtown, in EPSG:2263 feet
    features = [
        (236, box(x0, y0, x0 + FT, y0 + FT)),
        (237, box(x0 + FT, y0, x0 + 2 * FT, y0 + FT)),          # touches 236
        (238, box(x0, y0 + FT, x0 + FT, y0 + 2 * FT)),          # touches 236
        (238, box(x0 - FT, y0 + FT, x0, y0 + 2 * FT)),          # a second part of 238
        (4, box(x0 + 5 * FT, y0, x0 + 6 * FT, y0 + FT)),        # isolated
        (132, box(x0 + 2 * FT, y0, x0 + 3 * FT, y0 + FT)),      # touches 237 but is not in Manhattan
    ]
    zones = write_zones(tmp_path, features)
    table, summary, _ = build(zones, write_lookup(tmp_path / "l.csv"), "Manhattan", "EPSG:2263")
    assert table["LocationID"].to_list() == [4, 236, 237, 238]
    assert dict(zip(table["LocationID"], table["in_network"])) == {4: False, 236: True, 237: True, 238: True}
    assert summary["components"] == [3, 1]
    assert summary["outside_network"] == [4]
    # 238's two parts dissolve into one zone whose centroid is their common edge's midpoint.
    row = table.filter(table["LocationID"] == 238).row(0, named=True)
    assert row["x"] == pytest.approx(x0, abs=0.01)
    assert row["y"] == pytest.approx(y0 + 1.5 * FT, abs=0.01)
    assert 40.7 < row["lat"] < 40.8 and -74.05 < row["lon"] < -73.9
    # results/zones/distances.csv: both readings between every two zones of the network (not 4), no diagonal.
    dist = distance_table(table)
    assert tuple(dist.columns) == DISTANCE_COLUMNS
    assert list(zip(dist["origin"], dist["destination"])) == [
        (236, 237), (236, 238), (237, 236), (237, 238), (238, 236), (238, 237)]
    net = table.filter(table["in_network"]).sort("LocationID")
    lat, lon = net["lat"].to_numpy(), net["lon"].to_numpy()
    assert dist["haversine_mi"][0] == pytest.approx(haversine_miles(lat[0], lon[0], lat[1], lon[1]))
    assert dist["haversine_mi"][0] == pytest.approx(1.0, rel=0.01)  # 236 and 237: centroids one mile apart
    assert dist["paper_mi"].to_list() == pytest.approx(paper_distance_miles(lat, lon)[~np.eye(3, dtype=bool)])


def test_zone_file_errors(tmp_path):
    lookup = write_lookup(tmp_path / "l.csv")
    (tmp_path / "bad.zip").write_bytes(b"not a zip")
    with pytest.raises(UserError, match="not a valid zip"):
        build(tmp_path / "bad.zip", lookup, "Manhattan", "EPSG:2263")
    with pytest.raises(UserError, match="not found"):
        build(tmp_path / "missing.zip", lookup, "Manhattan", "EPSG:2263")
    queens_only = write_zones(tmp_path, [(132, box(0, 0, 10, 10))])
    with pytest.raises(UserError, match="no shapes for the .* zones of borough 'Manhattan'"):
        build(queens_only, lookup, "Manhattan", "EPSG:2263")
    with pytest.raises(UserError, match="zones.metric_crs"):
        build(write_zones(tmp_path, [(236, box(0, 0, 10, 10))]), lookup, "Manhattan", "EPSG:999999")


@requires_real
def test_official_shapefile(tmp_path):
    table, summary, _ = build(shapefile_zip(tmp_path / "z.zip"), LOOKUP, "Manhattan", "EPSG:2263")
    assert summary["network_zones"] == 64
    assert summary["outside_network"] == [103, 153, 202]
    assert summary["lookup_zones_without_shape"] == [104, 105]
    # Zone 161 (Midtown Center) lies in Midtown.
    r = table.filter(table["LocationID"] == 161).row(0, named=True)
    assert abs(r["lat"] - 40.758) < 0.01 and abs(r["lon"] + 73.978) < 0.01
    # Reading the .shp directly gives the same table as the zip.
    direct, _, _ = build(SHAPEFILE, LOOKUP, "Manhattan", "EPSG:2263")
    assert np.allclose(direct["lat"].to_numpy(), table["lat"].to_numpy())


def test_shapes_file_is_deterministic_whatever_its_temporary_name(tmp_path):
    """The GeoJSON names its layer after the file unless told otherwise; atomic writes use temp names."""
    import geopandas as gpd
    import shapely

    from pipeline.zones import write_shapes

    zones = gpd.GeoDataFrame({"LocationID": [4, 12], "in_network": [True, False]},
                             geometry=[shapely.box(0, 0, 1000, 1000), shapely.box(2000, 0, 2500, 700)],
                             crs="EPSG:2263")
    write_shapes(zones, tmp_path / ".a.tmp1.geojson")
    write_shapes(zones, tmp_path / ".b.tmp2.geojson")
    assert (tmp_path / ".a.tmp1.geojson").read_bytes() == (tmp_path / ".b.tmp2.geojson").read_bytes()
