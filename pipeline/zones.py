"""Stage ``zones``: the borough's taxi zones, their centroids and the connected network.

The paper's network is Manhattan "minus some isolated zones [that] have no ground
connection with others". We rebuild it from the shapefile: zones of ``borough``
(membership by the zone lookup, as in ``clean``), dissolved by LocationID (the TLC
file has several features for 56 and 103), centroids computed in the planar CRS
``zones.metric_crs`` (US feet for EPSG:2263) and then expressed in WGS84, and the
zone adjacency graph (two zones are adjacent when their polygons intersect). The
largest connected component is the network; the other zones are flagged.

On the official TLC shapefile this gives 64 connected Manhattan zones and three
isolated ones (103 the Liberty/Ellis/Governor's islands, 153 Marble Hill,
202 Roosevelt Island); the paper says 63, and the authors' published matrix
names them: the 64 minus zone 194 (Randalls Island).

Outputs: ``data/zones/zones.csv`` (LocationID, zone, borough, lat, lon, x, y,
component, in_network), ``results/zones/summary.json``,
``results/zones/shapes.geojson``, the zones' outlines simplified to
``SIMPLIFY_FT`` in the metric CRS with their network flag, which the fits
report draws as a map, and ``results/zones/distances.csv``, both distance readings
(:mod:`pipeline.geo`) between every two zones of the network, which the fits report
compares with the paper's table (:mod:`common.contracts.fits`).
"""

from __future__ import annotations

import sys
import zipfile
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import polars as pl
from pyogrio.errors import DataLayerError, DataSourceError
from pyproj import CRS
from pyproj.exceptions import CRSError
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from common import paths
from common.errors import UserError, run_main
from common.io import atomic_outputs, write_json
from common.params import load
from common.contracts.fits import DISTANCES
from pipeline.geo import distance_matrix_miles, paper_distance_miles
from pipeline.schema import ZonesView
from pipeline.tlc import RawLabel, borough_ids, read_lookup

PAPER_NETWORK_ZONES = 63
PAPER_DROPPED = [194]  # the connected zone missing from the authors' 63-zone matrix (paper/README.md)
SIMPLIFY_FT = 60  # outline tolerance of the map's shapes: invisible at report size, ~20x fewer vertices


def read_zone_file(path: str | Path, label: object = None) -> gpd.GeoDataFrame:
    """Read a TLC zone shapefile (or a zip of one) with a ``LocationID`` column.

    Messages start with ``label`` (default: the path): the stage passes the user's file it came from.
    """
    path = Path(path)
    label = label or path
    if not path.is_file():
        raise UserError(f"{label}: zone file not found")
    if path.suffix.lower() == ".zip":
        try:
            with zipfile.ZipFile(path) as z:
                shps = [n for n in z.namelist() if n.lower().endswith(".shp")]
        except zipfile.BadZipFile:
            raise UserError(f"{label}: zone file is not a valid zip archive") from None
        if len(shps) != 1:
            raise UserError(f"{label}: expected exactly one .shp inside the zip, found {shps or 'none'}")
        source = f"zip://{path.resolve()}!{shps[0]}"
    else:
        source = str(path)
    try:
        gdf = gpd.read_file(source, engine="pyogrio")
    except (DataSourceError, DataLayerError, OSError) as exc:  # GDAL's text says what is wrong
        raise UserError(f"{label}: cannot read the zone shapefile: {exc}") from None
    cols = {c.lower(): c for c in gdf.columns}
    if "locationid" not in cols:
        raise UserError(f"{label}: zone file has no LocationID column (columns: {', '.join(gdf.columns)})")
    gdf = gdf.rename(columns={cols["locationid"]: "LocationID"})
    if gdf.crs is None:
        raise UserError(f"{label}: zone file has no coordinate reference system (.prj missing?)")
    gdf["LocationID"] = _integer_ids(gdf["LocationID"], label)
    return gdf[["LocationID", "geometry"]]


def _integer_ids(ids: pd.Series, label: object) -> pd.Series:
    """The LocationID column as int64; empty or fractional IDs are a UserError, not a cast's ValueError."""
    numeric = pd.to_numeric(ids, errors="coerce")
    bad = ids[numeric.isna() | (numeric % 1 != 0)]
    if len(bad):
        raise UserError(f"{label}: column LocationID has non-integer values, e.g. {bad.head(3).tolist()}")
    return numeric.astype("int64")


def adjacency_components(geoms: gpd.GeoSeries) -> np.ndarray:
    """Label of the connected component of each geometry (adjacent = intersecting)."""
    left, right = geoms.sindex.query(geoms, predicate="intersects")
    n = len(geoms)
    graph = coo_matrix((np.ones(len(left)), (left, right)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels


def check_metric_crs(metric_crs: str) -> None:
    """``zones.metric_crs`` must name a projected CRS (centroids are computed in its plane)."""
    try:
        crs = CRS.from_user_input(metric_crs)
    except CRSError as exc:
        raise UserError(f"zones.metric_crs: {metric_crs!r} is not a coordinate reference system: {exc}") from None
    if not crs.is_projected:
        raise UserError(f"zones.metric_crs: {metric_crs!r} is not a projected (planar) CRS; centroids need one, "
                        "e.g. EPSG:2263")


def build(zone_path, lookup_path, borough: str, metric_crs: str, zone_label: object = None,
          lookup_label: object = None) -> tuple[pl.DataFrame, dict, gpd.GeoDataFrame]:
    """The zones table, summary and dissolved zones; messages name the files by their labels (default: paths)."""
    zone_label, lookup_label = zone_label or zone_path, lookup_label or lookup_path
    check_metric_crs(metric_crs)
    lookup = read_lookup(lookup_path, lookup_label)
    ids = borough_ids(lookup, borough, lookup_label)
    gdf = read_zone_file(zone_path, zone_label)
    gdf = gdf[gdf["LocationID"].isin(ids)]
    if gdf.empty:
        raise UserError(
            f"{zone_label}: no shapes for the {len(ids)} zones of borough '{borough}' in {lookup_label}"
        )
    gdf = gdf.to_crs(metric_crs)
    zones = gdf.dissolve(by="LocationID", sort=True).reset_index()
    zones["geometry"] = zones.geometry.make_valid()
    cent = zones.geometry.centroid
    cent_ll = cent.to_crs("EPSG:4326")
    labels = adjacency_components(zones.geometry)
    sizes = np.bincount(labels)
    main = int(np.argmax(sizes))
    # Renumber components by decreasing size (ties: smallest LocationID first) for stable output.
    order = sorted(range(len(sizes)), key=lambda c: (-sizes[c], int(zones["LocationID"][labels == c].min())))
    rank = np.empty(len(sizes), dtype=int)
    rank[order] = np.arange(len(sizes))
    names = dict(zip(lookup["LocationID"].to_list(), lookup["Zone"].to_list()))
    table = pl.DataFrame(
        {
            "LocationID": zones["LocationID"].to_numpy().astype(np.int64),
            "zone": [names.get(int(i), "") for i in zones["LocationID"]],
            "borough": borough,
            "lat": cent_ll.y.to_numpy().round(7),
            "lon": cent_ll.x.to_numpy().round(7),
            "x": cent.x.to_numpy().round(2),
            "y": cent.y.to_numpy().round(2),
            "component": rank[labels].astype(np.int64),
            "in_network": labels == main,
        }
    )
    no_shape = sorted(set(ids) - set(table["LocationID"].to_list()))
    isolated = table.filter(~pl.col("in_network"))["LocationID"].to_list()
    summary = {
        "borough": borough,
        "lookup_zones": len(ids),
        "zones_with_shape": table.height,
        "lookup_zones_without_shape": no_shape,
        "components": [int(sizes[c]) for c in order],
        "network_zones": int(sizes[main]),
        "outside_network": isolated,
        "paper_network_zones": PAPER_NETWORK_ZONES,
        "paper_dropped": PAPER_DROPPED,
        "metric_crs": metric_crs,
    }
    zones["in_network"] = labels == main
    return table, summary, zones


def write_shapes(zones: gpd.GeoDataFrame, path: Path) -> None:
    """The zones' simplified outlines and network flags as GeoJSON (for the report's map)."""
    shapes = gpd.GeoDataFrame(
        {"LocationID": zones["LocationID"].astype("int64"), "in_network": zones["in_network"].astype(bool)},
        geometry=zones.geometry.simplify(SIMPLIFY_FT).set_precision(0.01), crs=zones.crs,
    )
    shapes.to_file(path, driver="GeoJSON", engine="pyogrio", layer="zones")  # a fixed name, not the temp file's


def distance_table(table: pl.DataFrame) -> pl.DataFrame:
    """Both distance readings (miles) between every two zones of the network, origin != destination."""
    net = table.filter(pl.col("in_network")).sort("LocationID")
    ids = net["LocationID"].to_numpy()
    lat, lon = net["lat"].to_numpy(), net["lon"].to_numpy()
    hav, pap = distance_matrix_miles(lat, lon), paper_distance_miles(lat, lon)
    i, j = np.nonzero(~np.eye(len(ids), dtype=bool))
    return pl.DataFrame({"origin": ids[i], "destination": ids[j], "haversine_mi": hav[i, j], "paper_mi": pap[i, j]})


def main() -> None:
    params = load(ZonesView)
    # Errors name the user's files (data.local.* or data.urls.*) beside the copies in data/raw.
    table, summary, zones = build(paths.RAW_ZONES, paths.RAW_LOOKUP, params.borough, params.zones.metric_crs,
                                  RawLabel(paths.RAW_ZONES), RawLabel(paths.RAW_LOOKUP))
    outputs = (paths.ZONES_TABLE, paths.ZONES_SUMMARY, paths.ZONES_SHAPES, DISTANCES)
    with atomic_outputs(*outputs) as (t_table, t_sum, t_shapes, t_dist):
        table.write_csv(t_table)
        write_json(t_sum, summary)
        write_shapes(zones, t_shapes)
        distance_table(table).write_csv(t_dist, float_precision=6)
    print(
        f"{summary['network_zones']} connected {params.borough} zones; outside the network: "
        f"{summary['outside_network']}",
        file=sys.stderr,
    )


if __name__ == "__main__":
    run_main(main)
