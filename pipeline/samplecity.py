"""The sample city: an offline, seeded, TLC-format December 2019 built from the paper's figures.

:func:`generate` writes three files that later stages cannot tell from the real TLC downloads:

* ``trips.parquet``: a month of yellow-taxi trips in the TLC 2019 schema;
* ``taxi_zones.zip``: a zone shapefile in EPSG:2263 with the TLC attribute columns;
* ``taxi_zone_lookup.csv``: the TLC lookup (quoted, CRLF, 265 rows).

Its only inputs are the paper's published tables (``pipeline/paperdata``): nothing of the real
TLC files (names, shapes or rows) is used. It is calibrated so that the pipeline recovers the
paper's facts:

* the cleaning funnel of the appendix (6,896,317 -> 294,597 -> 255,183 -> 237,727 -> 200,761),
  exactly, by building the month from row categories of exact sizes (:func:`category_sizes`);
* the per-zone 8-9 AM weekday pickups of 1-21 December (the paper's demand table), exactly,
  so the top 20 zones are the 20 zones of the paper's distance table;
* zone centroids of those 20 zones at the positions recovered from the paper's (lat/lon-swapped)
  distance table (:mod:`pipeline.geo`), so the swapped computation on the sample city's
  centroids reproduces that table;
* about 46,472 expected passenger arrivals per 10 hours among the 20 zones (the paper's test
  episode has 46,377), through a gravity model of destinations;
* the dirt of real TLC files, at rates that give the paper's 93% cleaning pass rate.

How the month is built (all counts at the default 6,896,317 rows):

* C, 6,601,720 rows with pickups outside 08:00-09:00 (a daily profile over all 31 days, plus a
  few dated 2019-11-30, 2020-01-01, 2008-12-31 and 2009-01-01);
* B, 39,414 window rows with a pickup or dropoff outside Manhattan (airports, the other
  boroughs, zones 264/265);
* A2, 17,456 window rows inside Manhattan spoilt by exactly one kind of dirt, of the kinds and
  shares of :data:`DIRT_MIX` (congestion surcharge 0, passenger count 0, trip time, rate code,
  distance, MTA tax, fare/total, the null group, improvement surcharge, dates outside the
  month); C and B rows carry the same kinds of dirt at :data:`BACKGROUND_DIRT_RATE`;
* A1, 237,727 clean rows: the paper's per-zone weekday table over the 15 weekdays of 1-21
  December (plus small counts for the component's six zones missing from it), 14,080 rows on
  the weekend days of 1-21 December and 36,966 on 22-31 December.

With fewer rows (``data.sample_rows``) C shrinks first; below the window's 294,597 rows every
category shrinks in proportion (:func:`category_sizes`). Rows are written day by day, in pickup
order within a day, in row groups of about a million rows.

Everything random comes from ``numpy.random.SeedSequence(seed)``, one spawned stream per
component (:data:`STREAMS`); the same arguments give byte-identical files. The Manhattan
geometry does not depend on the seed at all.
"""

from __future__ import annotations

import datetime as dt
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import shapely
from pyproj import Transformer
from scipy.optimize import brentq

from pipeline import geo
from pipeline.errors import PipelineError

GENERATOR_VERSION = "1.0"
PAPERDATA = Path(__file__).resolve().parent / "paperdata"

CALIBRATED_YEAR, CALIBRATED_MONTH = 2019, 12

#: The paper's December 2019 row counts (``cleaning_funnel_dec2019.csv``).
FULL_MONTH_ROWS = 6_896_317
MIN_ROWS = 10_000

METRIC_CRS = "EPSG:2263"  # NAD83 / New York Long Island, US survey feet
FT_PER_MI = 5280.0

# ------------------------------------------------------------------------ the zones
#: Manhattan's LocationIDs in the TLC lookup (69 rows; 104 and 105 have no shape of their own).
MANHATTAN = (
    4, 12, 13, 24, 41, 42, 43, 45, 48, 50, 68, 74, 75, 79, 87, 88, 90, 100, 103, 104, 105, 107,
    113, 114, 116, 120, 125, 127, 128, 137, 140, 141, 142, 143, 144, 148, 151, 152, 153, 158, 161,
    162, 163, 164, 166, 170, 186, 194, 202, 209, 211, 224, 229, 230, 231, 232, 233, 234, 236, 237,
    238, 239, 243, 244, 246, 249, 261, 262, 263,
)
#: Manhattan zones that touch no other zone (harbour islands, the zone north of the Harlem River
#: and the East River island): the zone adjacency graph has one 64-zone component plus these.
ISOLATED = (103, 153, 202)
#: LocationIDs of the lookup without a shape (the TLC file gives 56 two shapes, 103 three).
NO_SHAPE = (57, 104, 105)
AIRPORTS = {1: "EWR", 132: "Airports", 138: "Airports"}  # EWR; the Queens airports
UNKNOWN = (264, 265)

#: Non-Manhattan zone counts of the TLC lookup, by borough (EWR is zone 1 alone).
OUTER_BOROUGHS = {"Queens": 69, "Brooklyn": 61, "Bronx": 43, "Staten Island": 20}

#: Northern Manhattan zones of the sample city, outside the yellow-cab zone (14 as in TLC).
BORO_ZONE_MANHATTAN = (24, 41, 42, 74, 116, 120, 127, 128, 152, 153, 166, 194, 243, 244)


def borough_of() -> dict[int, str]:
    """Borough of every LocationID 1..265.

    Manhattan and the airports as in the TLC lookup; the other IDs are spread over Queens,
    Brooklyn, the Bronx and Staten Island with the TLC counts, interleaved in ID order (TLC IDs
    follow zone names alphabetically, so boroughs interleave). 56 and 57 stay together in Queens,
    like the two shapes of zone 56.
    """
    out: dict[int, str] = {z: "Manhattan" for z in MANHATTAN}
    out[1] = "EWR"
    out[132] = out[138] = out[56] = out[57] = "Queens"
    for z in UNKNOWN:
        out[z] = "Unknown"
    quota = dict(OUTER_BOROUGHS)
    quota["Queens"] -= 4
    rest = [z for z in range(1, 264) if z not in out]
    total, placed = sum(quota.values()), {b: 0 for b in quota}
    for k, z in enumerate(rest, start=1):
        # Bresenham-like interleave: the borough furthest behind its share gets the next ID.
        b = max(quota, key=lambda b: (quota[b] * k / total - placed[b], quota[b]))
        out[z] = b
        placed[b] += 1
    return dict(sorted(out.items()))


def service_zone(z: int, borough: str) -> str:
    if z in AIRPORTS:
        return AIRPORTS[z]
    if borough == "Unknown":
        return "N/A"
    if borough == "Manhattan" and z not in BORO_ZONE_MANHATTAN:
        return "Yellow Zone"
    return "Boro Zone"


def zone_name(z: int, borough: str) -> str:
    """Synthetic zone names (the TLC names are not copied)."""
    if z == 264:
        return "NV"
    if z == 265:
        return "NA"
    return f"Sample zone {z}"


def lookup_table() -> pd.DataFrame:
    """The lookup: LocationID, Borough, Zone, service_zone for 1..265."""
    rows = [(z, b, zone_name(z, b), service_zone(z, b)) for z, b in borough_of().items()]
    return pd.DataFrame(rows, columns=["LocationID", "Borough", "Zone", "service_zone"])


def write_lookup(path: Path) -> None:
    """TLC format: quoted header and strings, unquoted IDs, CRLF line ends."""
    lines = ['"LocationID","Borough","Zone","service_zone"']
    for r in lookup_table().itertuples(index=False):
        lines.append(f'{r.LocationID},"{r.Borough}","{r.Zone}","{r.service_zone}"')
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("ascii"))


# ------------------------------------------------------------------------ paper data
def paper_demand() -> pd.Series:
    """The paper's 8-9 AM weekday pickups, 1-21 December 2019, by LocationID (58 zones)."""
    df = pd.read_csv(PAPERDATA / "zone_demand_8to9am_weekdays_dec1to21_2019.csv")
    return pd.Series(df["pickups"].to_numpy(), index=df["LocationID"].to_numpy(), name="pickups")


def paper_distance_table() -> tuple[list[int], np.ndarray]:
    df = pd.read_csv(PAPERDATA / "distance_miles_20_zones.csv", index_col=0)
    return [int(c) for c in df.columns], df.to_numpy(dtype=float)


def paper_funnel() -> dict[str, int]:
    df = pd.read_csv(PAPERDATA / "cleaning_funnel_dec2019.csv")
    rows = df["rows_remaining"].astype(int).tolist()
    return dict(zip(["raw", "window", "manhattan", "clean", "before_holiday"], rows))


# ------------------------------------------------------------------------- geometry
# The map is laid out in "axis miles" (u, v) around Midtown: u along Manhattan's long axis
# (bearing 29 degrees, positive uptown), v across it (positive towards the East River). A rigid
# map takes (u, v) to EPSG:2263 feet, where the zones are built and their centroids computed.
#
# Manhattan (:func:`manhattan_zones`): Voronoi cells of seeds inside a synthetic island outline,
# the paper's 20 zones seeded on their recovered positions, the others on a hand-drawn layout
# relaxed by Lloyd steps; a few damped seed moves bring the 20 cells' centroids close to their
# targets, and a Newton step on the shared vertices makes them exact. The other boroughs are
# coarse Lloyd-relaxed Voronoi cells across "rivers" from the island.

#: The island's outline: (u, west edge v, east edge v), south tip to north tip, miles. Beside the
#: Upper East Side the east shore is drawn where the recovered positions of the 20 zones need
#: it (three zones abreast between the park and the river), not where the real shore is.
ISLAND_PROFILE = (
    (-4.35, -0.10, 0.05),
    (-4.05, -0.50, 0.30),
    (-3.40, -0.80, 0.75),
    (-2.60, -0.95, 1.10),
    (-1.80, -1.05, 1.15),
    (-1.00, -1.10, 1.00),
    (0.00, -1.20, 0.95),
    (1.00, -1.32, 0.84),
    (2.00, -1.35, 0.82),
    (3.00, -1.28, 0.84),
    (4.00, -1.10, 0.92),
    (4.60, -1.00, 1.05),
    (5.30, -0.95, 0.75),
    (6.20, -0.70, 0.55),
    (7.20, -0.55, 0.45),
    (8.20, -0.45, 0.35),
    (8.90, -0.15, 0.10),
)

#: Starting seeds (u, v) of the Manhattan zones that are not among the paper's 20 (the 20 are
#: placed on the positions recovered from the paper's table). A synthetic layout: downtown
#: zones south of Union Square, a few Midtown zones between the 20, Harlem and the northern
#: zones up to the island's tip. The seeds then relax (Lloyd steps) while the 20 are pinned.
FREE_SEEDS = {
    246: (-0.90, -1.00), 50: (0.45, -1.05), 90: (-1.45, -0.15), 158: (-1.75, -0.85),
    249: (-2.15, -0.60), 113: (-1.75, -0.25), 114: (-2.35, -0.15), 79: (-1.85, 0.35),
    4: (-2.00, 0.85), 224: (-1.45, 0.90), 125: (-2.65, -0.60), 211: (-2.70, -0.15),
    144: (-2.60, 0.30), 148: (-2.55, 0.80), 232: (-3.00, 0.75), 45: (-3.05, 0.30),
    231: (-3.10, -0.45), 209: (-3.45, 0.30), 261: (-3.45, -0.25), 13: (-3.70, -0.55),
    87: (-3.70, 0.10), 88: (-4.00, -0.05), 12: (-4.20, -0.20),
    163: (0.75, -0.35), 230: (0.05, -0.22), 164: (-0.62, 0.12), 233: (0.15, 0.72),
    137: (-0.62, 0.72), 43: (2.20, -0.30),
    24: (3.25, -0.90), 151: (3.60, -0.50), 75: (3.20, 0.55), 74: (4.10, 0.55),
    41: (4.00, -0.30), 166: (4.00, -0.95), 42: (4.90, -0.10), 152: (4.70, -0.75),
    194: (4.70, 0.75), 116: (5.50, -0.50), 244: (6.40, -0.20), 120: (6.60, 0.25),
    243: (7.30, -0.05), 127: (8.00, 0.05), 128: (8.45, -0.20),
}
#: Isolated zones: (u, v) rectangles (u0, u1, v0, v1), off the island and touching nothing.
ISOLATED_RECTS = {
    103: ((-5.05, -4.75, 0.20, 0.50), (-4.66, -4.56, -1.50, -1.40), (-5.36, -5.26, -1.35, -1.25)),
    153: ((9.05, 9.35, -0.05, 0.35),),
    202: ((0.55, 2.35, 1.10, 1.20),),
}
RIVER_GAP_MI = 0.15

#: Outer-borough land as (u, v) polygons (coarse); cells are Voronoi regions of random seeds.
OUTER_REGIONS = {
    "Bronx": ((4.4, 1.25), (5.3, 0.95), (6.2, 0.75), (7.2, 0.65), (8.2, 0.55), (8.9, 0.40),
              (9.0, -1.3), (14.0, -1.3), (14.0, 7.0), (4.4, 7.0)),
    "Queens": ((-1.8, 1.40), (4.3, 1.40), (4.3, 7.0), (3.0, 13.0), (-3.5, 14.0), (-5.0, 9.0)),
    "Brooklyn": ((-1.8, 1.40), (-5.0, 9.0), (-11.0, 7.0), (-11.5, 2.0), (-6.0, 0.6),
                 (-4.4, 0.95), (-3.4, 1.30)),
    "Staten Island": tuple((-14.7 + 3.6 * np.cos(t), -1.8 + 2.6 * np.sin(t))
                           for t in np.linspace(0, 2 * np.pi, 16, endpoint=False)),
    "EWR": ((-9.3, -7.4), (-8.1, -7.4), (-8.1, -5.9), (-9.3, -5.9)),
}
#: Where the airports' cells are (u, v): the cell nearest each point gets the airport's ID.
AIRPORT_SITES = {132: (-1.6, 13.2), 138: (4.0, 4.2)}


@dataclass(frozen=True)
class AxisFrame:
    """Rigid map between axis miles (u, v) and EPSG:2263 feet."""

    x0: float
    y0: float
    bearing_deg: float = geo.MANHATTAN_AXIS_BEARING_DEG

    @classmethod
    def at_midtown(cls) -> AxisFrame:
        x0, y0 = _to_metric().transform(geo.MIDTOWN[1], geo.MIDTOWN[0])
        return cls(float(x0), float(y0))

    def to_ft(self, uv) -> np.ndarray:
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        b = np.radians(self.bearing_deg)
        east = uv[:, 0] * np.sin(b) + uv[:, 1] * np.cos(b)
        north = uv[:, 0] * np.cos(b) - uv[:, 1] * np.sin(b)
        return np.c_[self.x0 + FT_PER_MI * east, self.y0 + FT_PER_MI * north]

    def to_uv(self, xy) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        b = np.radians(self.bearing_deg)
        east, north = (xy[:, 0] - self.x0) / FT_PER_MI, (xy[:, 1] - self.y0) / FT_PER_MI
        return np.c_[east * np.sin(b) + north * np.cos(b), east * np.cos(b) - north * np.sin(b)]

    def polygon(self, uv) -> shapely.Polygon:
        return shapely.Polygon(self.to_ft(uv))


def _to_metric() -> Transformer:
    return Transformer.from_crs("EPSG:4326", METRIC_CRS, always_xy=True)


def _to_lonlat() -> Transformer:
    return Transformer.from_crs(METRIC_CRS, "EPSG:4326", always_xy=True)


def island_polygon(frame: AxisFrame) -> shapely.Polygon:
    west = [(u, w) for u, w, _ in ISLAND_PROFILE]
    east = [(u, e) for u, _, e in reversed(ISLAND_PROFILE)]
    return frame.polygon(west + east)


def _rect(frame: AxisFrame, r) -> shapely.Polygon:
    u0, u1, v0, v1 = r
    return frame.polygon([(u0, v0), (u1, v0), (u1, v1), (u0, v1)])


def target_positions() -> tuple[dict[int, tuple[float, float]], geo.Recovery]:
    """(lat, lon) of the paper's 20 zones, recovered from the distance table."""
    ids, D = paper_distance_table()
    rec = geo.recover_paper_positions(D, ids)
    return {z: (float(a), float(o)) for z, a, o in zip(ids, rec.lat, rec.lon)}, rec


def _voronoi(points: np.ndarray, domain: shapely.Geometry) -> np.ndarray:
    """Voronoi cells of ``points`` (in input order) clipped to ``domain``."""
    env = shapely.box(*domain.buffer(FT_PER_MI * 20).bounds)
    cells = shapely.voronoi_polygons(shapely.MultiPoint(points), extend_to=env, ordered=True)
    return shapely.intersection(np.asarray(cells.geoms), domain)


def _relaxed_seeds(frame: AxisFrame, target: np.ndarray, domain: shapely.Geometry,
                   iterations: int = 40) -> np.ndarray:
    """Seeds: the targets (pinned) then :data:`FREE_SEEDS` after damped Lloyd steps.

    The free seeds move half-way to their cell's centroid each step, which spreads them into
    compact cells around the fixed targets.
    """
    seeds = np.vstack([target, frame.to_ft([FREE_SEEDS[z] for z in sorted(FREE_SEEDS)])])
    n = len(target)
    for _ in range(iterations):
        cent = shapely.get_coordinates(shapely.centroid(_voronoi(seeds, domain)))
        seeds[n:] += 0.5 * (cent[n:] - seeds[n:])
    return seeds


def _closest_voronoi(seeds: np.ndarray, target: np.ndarray, domain: shapely.Geometry,
                     iterations: int = 60, step: float = 0.2) -> list[shapely.Geometry]:
    """Voronoi cells with the pinned cells' centroids as close to the targets as seeds allow.

    Each step moves a pinned seed by ``step * (target - centroid)``. Voronoi centroids are not
    always reachable this way (the iteration may start to cycle), so the best partition seen is
    kept; :func:`_pin_centroids` then closes the remaining gap exactly.
    """
    seeds = seeds.copy()
    n = len(target)
    best: tuple[float, np.ndarray] = (np.inf, np.empty(0))
    for _ in range(iterations + 1):
        cells = _voronoi(seeds, domain)
        gap = target - shapely.get_coordinates(shapely.centroid(cells[:n]))
        err = float(np.hypot(gap[:, 0], gap[:, 1]).max())
        if err < best[0]:
            best = (err, cells)
        seeds[:n] += step * gap
    return list(best[1])


def _merge_strays(cells: list[shapely.Geometry]) -> list[shapely.Polygon]:
    """Give every detached piece of a cell to the neighbour sharing most of its boundary."""
    cells = list(cells)
    for k, c in enumerate(cells):
        if c.geom_type != "MultiPolygon":
            continue
        parts = sorted(c.geoms, key=lambda g: -g.area)
        cells[k] = parts[0]
        for piece in parts[1:]:
            shared = [-1.0 if j == k else cells[j].intersection(piece.boundary).length for j in range(len(cells))]
            j = int(np.argmax(shared))
            cells[j] = shapely.union(cells[j], piece)
    bad = [k for k, c in enumerate(cells) if c.geom_type != "Polygon"]
    if bad:
        raise RuntimeError(f"sample city geometry: cells {bad} are not simple polygons")
    return cells


class _Mesh:
    """A partition as shared vertices and rings of vertex indices (so shared edges move together)."""

    def __init__(self, cells: list[shapely.Polygon], origin: np.ndarray):
        self.origin = origin
        index: dict[tuple[float, float], int] = {}
        verts: list[np.ndarray] = []
        self.rings: list[np.ndarray] = []
        for c in cells:
            ring = []
            for p in np.asarray(c.exterior.coords)[:-1] - origin:
                key = (round(float(p[0]), 3), round(float(p[1]), 3))
                if key not in index:
                    index[key] = len(verts)
                    verts.append(p)
                ring.append(index[key])
            self.rings.append(np.array(ring))
        self.V = np.array(verts)

    def centroids(self, V: np.ndarray, which: range) -> np.ndarray:
        out = np.empty((len(which), 2))
        for i, k in enumerate(which):
            p = V[self.rings[k]]
            q = np.roll(p, -1, axis=0)
            cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
            out[i] = ((p + q) * cross[:, None]).sum(axis=0) / (3.0 * cross.sum())
        return out

    def valid(self, V: np.ndarray) -> bool:
        return all(shapely.Polygon(V[r]).is_valid for r in self.rings)

    def polygons(self, V: np.ndarray) -> list[shapely.Polygon]:
        return [shapely.Polygon(V[r] + self.origin) for r in self.rings]


def _pin_centroids(cells: list[shapely.Polygon], target: np.ndarray, origin: np.ndarray, *,
                   tol_ft: float = 1e-4, max_iter: int = 30) -> list[shapely.Polygon]:
    """Move shared vertices so the first ``len(target)`` cells have exactly the target centroids.

    Newton steps on the vertices of the pinned cells: the smallest weighted move that cancels
    the centroid error to first order, where a vertex's move is weighted by its shortest edge
    (so short edges do not collapse), halved until every ring stays a valid polygon. Shared
    vertices move together, so the cells still tile the island without gaps or overlaps.
    """
    mesh = _Mesh(cells, origin)
    n = len(target)
    tgt = target - origin
    pins = range(n)
    touched = np.unique(np.concatenate(mesh.rings[:n]))
    scale = np.full(len(mesh.V), np.inf)
    for ring in mesh.rings:
        p = mesh.V[ring]
        edge = np.hypot(*(np.roll(p, -1, axis=0) - p).T)
        scale[ring] = np.minimum(scale[ring], np.minimum(edge, np.roll(edge, 1)))
    w = np.repeat(scale[touched], 2)
    V = mesh.V.copy()
    h = 0.01  # feet, finite-difference step
    for _ in range(max_iter):
        r = (mesh.centroids(V, pins) - tgt).ravel()
        err = float(np.abs(r).max())
        if err < tol_ft:
            return mesh.polygons(V)
        J = np.empty((2 * n, 2 * len(touched)))
        for j, vi in enumerate(touched):
            for d in range(2):
                Vp, Vm = V.copy(), V.copy()
                Vp[vi, d] += h
                Vm[vi, d] -= h
                J[:, 2 * j + d] = ((mesh.centroids(Vp, pins) - mesh.centroids(Vm, pins)) / (2 * h)).ravel()
        Jw = J * w
        move = (-w * (Jw.T @ np.linalg.solve(Jw @ Jw.T, r))).reshape(-1, 2)
        step = 1.0
        while step > 1e-3:
            trial = V.copy()
            trial[touched] += step * move
            if mesh.valid(trial) and np.abs(mesh.centroids(trial, pins) - tgt).max() < err:
                V = trial
                break
            step /= 2
        else:
            break
    raise RuntimeError(f"sample city geometry: zone centroids did not converge (error {err:.3g} ft)")


def manhattan_zones(frame: AxisFrame) -> dict[int, shapely.Polygon]:
    """The 64 zones of the island's connected component, in EPSG:2263 feet.

    The paper's 20 zones have their polygon centroids exactly (1e-4 ft) on the positions
    recovered from the paper's distance table; the other zones are relaxed Voronoi cells.
    """
    targets, _ = target_positions()
    pinned = sorted(targets)
    lon = [targets[z][1] for z in pinned]
    lat = [targets[z][0] for z in pinned]
    target = np.c_[_to_metric().transform(lon, lat)]
    domain = island_polygon(frame)
    seeds = _relaxed_seeds(frame, target, domain)
    cells = _merge_strays(_closest_voronoi(seeds, target, domain))
    cells = _pin_centroids(cells, target, np.array([frame.x0, frame.y0]))
    return dict(zip(pinned + sorted(FREE_SEEDS), cells))


def isolated_zones(frame: AxisFrame, island: shapely.Geometry) -> list[tuple[int, shapely.Polygon]]:
    """Zones 103 (three islands), 153 and 202: small polygons clear of the island."""
    clear = island.buffer(RIVER_GAP_MI * FT_PER_MI)
    out = []
    for z, rects in ISOLATED_RECTS.items():
        for r in rects:
            poly = _rect(frame, r).difference(clear)
            if poly.geom_type != "Polygon" or poly.area < 0.5 * _rect(frame, r).area:
                raise RuntimeError(f"sample city geometry: isolated zone {z} collides with the island")
            out.append((z, poly))
    return out


def _random_points(region: shapely.Geometry, k: int, rng: np.random.Generator) -> np.ndarray:
    x0, y0, x1, y1 = region.bounds
    pts: list[np.ndarray] = []
    while len(pts) < k:
        cand = np.c_[rng.uniform(x0, x1, 4 * k), rng.uniform(y0, y1, 4 * k)]
        inside = shapely.contains_xy(region, cand[:, 0], cand[:, 1])
        pts.extend(cand[inside][: k - len(pts)])
    return np.array(pts)


def _lloyd_cells(region: shapely.Geometry, k: int, rng: np.random.Generator, iterations: int = 15) -> list:
    """``k`` compact cells tiling ``region``: Lloyd iterations from random seeds."""
    if k == 1:
        return [region]
    seeds = _random_points(region, k, rng)
    for _ in range(iterations):
        cells = _voronoi(seeds, region)
        seeds = shapely.get_coordinates(shapely.centroid(cells))
    return _merge_strays(list(_voronoi(seeds, region)))


def outer_zones(frame: AxisFrame, avoid: shapely.Geometry, rng: np.random.Generator
                ) -> list[tuple[int, str, shapely.Polygon]]:
    """Coarse zones of the other boroughs (LocationID, borough, polygon), off the island.

    ``avoid`` (Manhattan, with its isolated zones) is kept at a river's width. Each borough's
    zones get its LocationIDs in random order, except that the airports take the cells nearest
    their sites and zone 56 takes two neighbouring cells (the TLC file's duplicate).
    """
    boroughs = borough_of()
    clear = avoid.buffer(RIVER_GAP_MI * FT_PER_MI)
    taken = shapely.Polygon()
    out = []
    for name, outline in OUTER_REGIONS.items():
        region = frame.polygon(outline).difference(clear).difference(taken)
        if region.geom_type == "MultiPolygon":
            region = max(region.geoms, key=lambda g: g.area)
        taken = taken.union(region)
        ids = [z for z, b in boroughs.items() if b == name and z not in NO_SHAPE]
        if name == "Queens":
            ids.append(56)  # two shapes for 56; none for 57
        cells = _lloyd_cells(region, len(ids), rng)
        out.extend(_assign_ids(frame, cells, ids, name, rng))
    return out


def _assign_ids(frame: AxisFrame, cells: list, ids: list[int], borough: str,
                rng: np.random.Generator) -> list[tuple[int, str, shapely.Polygon]]:
    cent = shapely.get_coordinates(shapely.centroid(cells))
    free = list(range(len(cells)))
    owner: dict[int, int] = {}
    for z, site in AIRPORT_SITES.items():
        if z in ids:
            k = min(free, key=lambda c: float(np.hypot(*(cent[c] - frame.to_ft(site)[0]))))
            owner[k] = z
            free.remove(k)
    if ids.count(56) == 2:
        first = free[0]
        second = min(free[1:], key=lambda c: cells[first].distance(cells[c]) + 1e-9 * c)
        owner[first] = owner[second] = 56
        free.remove(first)
        free.remove(second)
    rest = [z for z in ids if z not in owner.values()]
    for k, z in zip(free, rng.permutation(rest)):
        owner[k] = int(z)
    return [(owner[k], borough, cells[k]) for k in range(len(cells))]


def _feature_location_ids() -> list[int]:
    """LocationID of each feature, in OBJECTID order 1..263 (TLC quirks: 57 -> 56, 104/105 -> 103)."""
    quirk = {57: 56, 104: 103, 105: 103}
    return [quirk.get(k, k) for k in range(1, 264)]


def zone_features(rng: np.random.Generator):
    """The zone shapefile's table (a GeoDataFrame in EPSG:2263) and the island polygon."""
    import geopandas as gpd

    frame = AxisFrame.at_midtown()
    manhattan = manhattan_zones(frame)
    island = shapely.union_all(list(manhattan.values()))
    isolated = isolated_zones(frame, island)
    avoid = shapely.union_all([island] + [p for _, p in isolated])
    shapes: dict[int, list[shapely.Polygon]] = {z: [p] for z, p in manhattan.items()}
    for z, p in isolated:
        shapes.setdefault(z, []).append(p)
    for z, _, p in outer_zones(frame, avoid, rng):
        shapes.setdefault(z, []).append(p)
    lookup = borough_of()
    loc = _feature_location_ids()
    geoms = [shapes[z].pop(0) for z in loc]
    leftover = {z: v for z, v in shapes.items() if v}
    if leftover:
        raise RuntimeError(f"sample city geometry: shapes without a feature: {sorted(leftover)}")
    gdf = gpd.GeoDataFrame(
        {
            "OBJECTID": np.arange(1, 264, dtype=np.int32),
            "Shape_Leng": 0.0,
            "Shape_Area": 0.0,
            "zone": [zone_name(z, lookup[z]) for z in loc],
            "LocationID": np.array(loc, dtype=np.int32),
            "borough": [lookup[z] for z in loc],
        },
        geometry=geoms,
        crs=METRIC_CRS,
    )
    # TLC quirk: Shape_Leng and Shape_Area are in degrees although the geometry is in feet.
    deg = gdf.geometry.to_crs("EPSG:4326")
    gdf["Shape_Leng"] = shapely.length(deg.values)
    gdf["Shape_Area"] = shapely.area(deg.values)
    return gdf


DBF_DATE = (2019 - 1900, 12, 1)  # dBASE header bytes 1-3: last update as YY (since 1900), MM, DD
ZIP_DATE = (2019, 12, 1, 0, 0, 0)


def write_zones(path: Path, gdf) -> None:
    """Zip of taxi_zones.shp/.shx/.dbf/.prj, byte-for-byte reproducible."""
    import tempfile

    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".zones-") as tmp:
        shp = Path(tmp) / "taxi_zones.shp"
        gdf.to_file(shp, driver="ESRI Shapefile", engine="pyogrio")
        dbf = shp.with_suffix(".dbf")
        raw = bytearray(dbf.read_bytes())
        raw[1:4] = bytes(DBF_DATE)  # GDAL stamps today's date here
        dbf.write_bytes(bytes(raw))
        with zipfile.ZipFile(path, "w") as zf:
            for ext in (".dbf", ".prj", ".shp", ".shx"):
                info = zipfile.ZipInfo(f"taxi_zones{ext}", date_time=ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.create_system = 3
                info.external_attr = 0o644 << 16
                zf.writestr(info, shp.with_suffix(ext).read_bytes(), compresslevel=6)


# --------------------------------------------------------------------------- the month
MONTH_START = dt.date(2019, 12, 1)
MONTH_DAYS = 31
HOLIDAY_CUTOFF = dt.date(2019, 12, 22)  # the appendix drops pickups from here on
WINDOW_HOUR = 8                          # the appendix's window: pickups 08:00-09:00

#: The paper's demand table counts weekday pickups of 1-21 December: these 15 days.
TABLE_DAYS = tuple(MONTH_START + dt.timedelta(d) for d in range(21)
                   if (MONTH_START + dt.timedelta(d)).weekday() < 5)
WEEKEND_DAYS = tuple(MONTH_START + dt.timedelta(d) for d in range(21)
                     if (MONTH_START + dt.timedelta(d)).weekday() >= 5)
HOLIDAY_DAYS = tuple(MONTH_START + dt.timedelta(d) for d in range(21, MONTH_DAYS))

#: 8-9 AM weekday pickups of the component zones missing from the paper's table, and of the
#: isolated zones (synthetic, all below the table's minimum of 155).
SMALL_ZONE_PICKUPS = {12: 96, 120: 41, 127: 118, 128: 23, 194: 12, 243: 137, 153: 3, 202: 6, 103: 0}

#: Kinds of dirt of the A2 rows (window, Manhattan, failing one cleaning rule) and their shares.
#: Each A2 row carries exactly one kind. Shares are set so that the mandated-surcharge and
#: passenger rules dominate, as in real 2019 files; the congestion kind is what makes
#: ``congestion_surcharge: [0.0, 2.5]`` pass about 96% instead of 93%.
DIRT_MIX = {
    "congestion": 0.450,     # congestion_surcharge 0.0 (a few -2.5)
    "passengers": 0.365,     # passenger_count 0
    "trip_time": 0.060,      # under 60 s (some dropoffs before pickups) or over 7200 s
    "ratecode": 0.035,       # RatecodeID 2-6 or 99
    "distance": 0.030,       # 0, negative, or over 20 mi
    "mta_tax": 0.025,        # 0.0 or -0.5
    "fare": 0.012,           # fare 0, or a refund with negative fare and total
    "nulls": 0.010,          # VendorID, passenger_count, RatecodeID, store_and_fwd_flag, payment_type null
    "improvement": 0.008,    # improvement_surcharge 0.0 or -0.3
    "outside_month": 0.005,  # pickup dated 2019-11-30, 2020-01-01 or 2008-12-31
}
#: Share of the rows that fail the window or Manhattan step (C, B) that carry some dirt too.
BACKGROUND_DIRT_RATE = 0.07


@dataclass(frozen=True)
class Categories:
    """Row counts of the categories the month is built from (see :func:`category_sizes`)."""

    outside_window: int          # C: pickup time of day outside 08:00-09:00
    not_manhattan: int           # B: window rows with pickup or dropoff outside Manhattan
    dirty: dict[str, int]        # A2: window Manhattan rows failing one cleaning rule, by kind
    table: dict[int, int]        # A1: clean weekday rows of 1-21 December, by pickup zone
    weekend: int                 # A1: clean rows of the weekend days of 1-21 December
    holiday: int                 # A1: clean rows of 22-31 December

    @property
    def window(self) -> int:
        return self.not_manhattan + self.manhattan

    @property
    def manhattan(self) -> int:
        return sum(self.dirty.values()) + self.clean

    @property
    def clean(self) -> int:
        return self.before_holiday + self.holiday

    @property
    def before_holiday(self) -> int:
        return sum(self.table.values()) + self.weekend

    @property
    def rows(self) -> int:
        return self.outside_window + self.window

    def funnel(self) -> dict[str, int]:
        """Rows left after each of the pipeline's cleaning steps."""
        return {"raw": self.rows, "window": self.window, "manhattan": self.manhattan,
                "clean": self.clean, "before_holiday": self.before_holiday,
                "weekdays": sum(self.table.values())}


def _largest_remainder(shares: np.ndarray, total: int) -> np.ndarray:
    """Integers proportional to ``shares`` summing exactly to ``total`` (Hamilton's method)."""
    shares = np.asarray(shares, dtype=float)
    raw = shares / shares.sum() * total
    out = np.floor(raw).astype(np.int64)
    short = total - int(out.sum())
    order = np.lexsort((np.arange(len(raw)), -(raw - out)))  # ties: lowest index first
    out[order[:short]] += 1
    return out


def category_sizes(rows: int) -> Categories:
    """Exact category sizes for a month of ``rows`` rows, calibrated to the paper's funnel.

    At the paper's 6,896,317 rows every step of the appendix's funnel is hit exactly. Fewer
    rows shrink the out-of-window category C first, so the calibrated window (and with it the
    exact demand table) survives down to 294,597 rows; below that, every window category is
    scaled down in proportion (C is then empty).
    """
    funnel = paper_funnel()
    demand = paper_demand()
    table = {int(z): int(n) for z, n in demand.items()}
    table.update(SMALL_ZONE_PICKUPS)
    dirty_total = funnel["manhattan"] - funnel["clean"]
    dirty = dict(zip(DIRT_MIX, _largest_remainder(np.array(list(DIRT_MIX.values())), dirty_total).tolist()))
    full = Categories(
        outside_window=funnel["raw"] - funnel["window"],
        not_manhattan=funnel["window"] - funnel["manhattan"],
        dirty=dirty,
        table=table,
        weekend=funnel["before_holiday"] - sum(table.values()),
        holiday=funnel["clean"] - funnel["before_holiday"],
    )
    if rows >= full.window:
        return Categories(rows - full.window, full.not_manhattan, full.dirty, full.table,
                          full.weekend, full.holiday)
    leaves = [full.not_manhattan, full.weekend, full.holiday, *full.dirty.values(), *full.table.values()]
    scaled = _largest_remainder(np.array(leaves), rows).tolist()
    nd, nt = len(full.dirty), len(full.table)
    return Categories(
        outside_window=0,
        not_manhattan=scaled[0],
        weekend=scaled[1],
        holiday=scaled[2],
        dirty=dict(zip(full.dirty, scaled[3:3 + nd])),
        table=dict(zip(full.table, scaled[3 + nd:3 + nd + nt])),
    )


# ---------------------------------------------------------------------- the zone model
#: The paper's test episode: 46,377 arrivals in 10 hours among the 20 zones; the expected count
#: of its Bernoulli draws is about 46,472 (see paper/README.md). The pipeline estimates
#: lambda_ij = N_ij / (15 days * 3600 s), so 15 weekday hours of trips between distinct top-20
#: zones must number 46,472 * 15 / 10.
EXPECTED_ARRIVALS_10H = 46_472
TABLE_HOURS = len(TABLE_DAYS)
TARGET_TOP20_TRIPS = EXPECTED_ARRIVALS_10H * TABLE_HOURS / 10

GRAVITY_LENGTH_MI = 1.5   # distance decay exp(-d / l) of destination choice
HOME_ATTRACTION = 0.5     # morning: residential zones attract half as many trips per pickup
NORTH_OF_UES_U = 2.8      # zones with centroids uptown of this (axis miles) count as residential
INTRAZONAL_FACTOR = 0.4   # trips within a zone are often walked instead
N_IDS = 265               # LocationIDs 1..265; arrays are indexed by LocationID - 1


@dataclass
class ZoneModel:
    """Centroids, distances and the destination-choice models of the sample city."""

    borough: np.ndarray       # (265,) borough per LocationID
    manhattan: np.ndarray     # (265,) bool, per the lookup
    dist: np.ndarray          # (265, 265) miles: great-circle between centroids
    weight: np.ndarray        # (265,) all-day pickup weights
    am_cdf: np.ndarray        # (265, 265) cumulative destination probabilities, 8-9 AM
    day_cdf: np.ndarray       # (265, 265) cumulative destination probabilities, rest of the day
    away_cdf: np.ndarray      # (265, 265) as day_cdf, but only to zones outside Manhattan
    beta: float               # calibrated attraction of zones outside the 20
    expected_top20: float     # expected 8-9 AM weekday trips between distinct top-20 zones

    def sample_destinations(self, cdf: np.ndarray, pu: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Dropoff LocationIDs for pickup LocationIDs ``pu`` (inverse CDF, all rows at once)."""
        o = pu - 1
        # Row o's CDF lives in (o, o + 1]: one search over the flattened, offset matrix.
        flat = (cdf + np.arange(N_IDS)[:, None]).ravel()
        k = np.searchsorted(flat, o + rng.random(len(pu)) * (1 - 1e-12), side="right")
        return (np.minimum(k - o * N_IDS, N_IDS - 1) + 1).astype(np.int64)


def _centroids(gdf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid lat/lon (EPSG:2263 centroid, then projected) and equal-area radius (mi) per ID."""
    lat = np.full(N_IDS, np.nan)
    lon = np.full(N_IDS, np.nan)
    radius = np.full(N_IDS, 0.5)
    merged = gdf.dissolve("LocationID")
    cent = merged.geometry.centroid
    lo, la = _to_lonlat().transform(cent.x.to_numpy(), cent.y.to_numpy())
    idx = merged.index.to_numpy() - 1
    lat[idx], lon[idx] = la, lo
    radius[idx] = np.sqrt(merged.geometry.area.to_numpy() / np.pi) / FT_PER_MI
    return lat, lon, radius


def _row_cdf(weights: np.ndarray) -> np.ndarray:
    """Row-wise cumulative distribution of non-negative weights (each row must have some)."""
    w = np.maximum(weights, 0.0)
    c = np.cumsum(w, axis=1)
    if not (c[:, -1] > 0).all():
        raise RuntimeError("sample city: a zone has no possible destination")
    c /= c[:, -1:]
    c[:, -1] = 1.0
    return c


def build_zone_model(gdf, rng: np.random.Generator) -> ZoneModel:
    """Distances between centroids and the calibrated gravity model of destinations.

    Morning (8-9 AM) trips from a Manhattan zone i go to Manhattan zone j with probability
    proportional to A_j exp(-d_ij / l): A_j is j's pickup weight, halved for residential zones
    (homes attract few morning trips: this makes the demand asymmetric, from the Upper East and
    West Sides into Midtown) and multiplied by beta outside the paper's 20 zones; d_ii is the
    mean distance within a disk of the zone's area. beta is solved so that the expected number
    of weekday trips between distinct top-20 zones is :data:`TARGET_TOP20_TRIPS`; trips within
    a zone are damped by :data:`INTRAZONAL_FACTOR`.
    """
    lookup = borough_of()
    borough = np.array([lookup[z] for z in range(1, N_IDS + 1)])
    manhattan = borough == "Manhattan"
    lat, lon, radius = _centroids(gdf)
    has_shape = ~np.isnan(lat)
    dist = geo.distance_matrix_miles(np.nan_to_num(lat, nan=40.75), np.nan_to_num(lon, nan=-73.98))
    np.fill_diagonal(dist, 128 / (45 * np.pi) * radius)
    dist[~has_shape, :] = dist[:, ~has_shape] = 3.0  # no shape (57, 104, 105) or unknown (264, 265)

    table = pd.Series(SMALL_ZONE_PICKUPS, dtype=float).add(paper_demand().astype(float), fill_value=0)
    weight = np.zeros(N_IDS)
    weight[table.index.to_numpy() - 1] = table.to_numpy()
    weight[manhattan & has_shape] = np.maximum(weight[manhattan & has_shape], 1.0)
    outer = ~manhattan & has_shape
    factor = {"Queens": 1.0, "Brooklyn": 1.0, "Bronx": 0.5, "Staten Island": 0.1, "EWR": 0.3}
    scale = np.array([factor.get(b, 0.0) for b in borough])
    weight[outer] = 300.0 * scale[outer] * rng.lognormal(0.0, 1.0, outer.sum())
    weight[[131, 137]] = 0.0  # airports handled by their own shares below

    ids, _ = paper_distance_table()
    top = np.zeros(N_IDS, bool)
    top[np.array(ids) - 1] = True
    dest = manhattan & has_shape
    frame = AxisFrame.at_midtown()
    uv = frame.to_uv(np.c_[_to_metric().transform(np.nan_to_num(lon, nan=-73.98), np.nan_to_num(lat, nan=40.75))])
    home = np.isin(np.arange(1, N_IDS + 1), geo.UPPER_EAST_SIDE + geo.UPPER_WEST_SIDE) | (uv[:, 0] > NORTH_OF_UES_U)
    origin = weight * dest  # weekday 8-9 AM pickups of the table (and the small zones)
    decay = np.exp(-dist / GRAVITY_LENGTH_MI)
    decay[np.diag_indices(N_IDS)] *= INTRAZONAL_FACTOR

    def gravity(beta: float) -> np.ndarray:
        attract = weight * dest * np.where(home, HOME_ATTRACTION, 1.0) * np.where(top, 1.0, beta)
        return decay * attract[None, :]

    def top20_trips(beta: float) -> float:
        g = gravity(beta)[np.ix_(dest, dest)]
        flow = origin[dest, None] * g / g.sum(axis=1, keepdims=True)
        t = top[dest]
        sub = flow[np.ix_(t, t)]
        return float(sub.sum() - np.trace(sub))

    beta = float(brentq(lambda b: top20_trips(b) - TARGET_TOP20_TRIPS, 0.05, 50.0, xtol=1e-12))
    am = gravity(beta)
    am[~dest] = decay[~dest] * (weight * dest)[None, :]  # from outside Manhattan into it (B rows)
    day = _day_destinations(dist, weight, manhattan, has_shape)
    away = day * ~manhattan[None, :]
    return ZoneModel(borough, manhattan, dist, weight, _row_cdf(am), _row_cdf(day), _row_cdf(away),
                     beta, top20_trips(beta))


#: All-day destination mix: share of trips from Manhattan that stay in Manhattan, go to the
#: airports or elsewhere; from the other boroughs, share that goes to Manhattan.
DAY_MIX = {"manhattan_stay": 0.88, "to_airport": 0.04, "outer_to_manhattan": 0.45, "unknown": 0.01}


def _day_destinations(dist, weight, manhattan, has_shape) -> np.ndarray:
    """Unnormalised all-day destination weights (265 x 265), for rows outside the window."""
    man = (manhattan & has_shape).astype(float)
    outer = (~manhattan & has_shape).astype(float)
    outer[[131, 137]] = 0.0
    airport = np.zeros(N_IDS)
    airport[[131, 137]] = [0.55, 0.45]
    unknown = np.zeros(N_IDS)
    unknown[[263, 264]] = [0.7, 0.3]

    def norm(m: np.ndarray) -> np.ndarray:
        s = m.sum(axis=1, keepdims=True)
        return np.divide(m, s, out=np.zeros_like(m), where=s > 0)

    to_man = norm(np.exp(-dist / GRAVITY_LENGTH_MI) * (weight * man)[None, :])
    to_outer = norm(np.exp(-dist / 4.0) * (weight * outer)[None, :])
    mix = DAY_MIX
    from_man = (mix["manhattan_stay"] * to_man + mix["to_airport"] * airport[None, :]
                + (1 - mix["manhattan_stay"] - mix["to_airport"] - mix["unknown"]) * to_outer
                + mix["unknown"] * unknown[None, :])
    from_out = (mix["outer_to_manhattan"] * to_man + 0.05 * airport[None, :]
                + (1 - mix["outer_to_manhattan"] - 0.05 - mix["unknown"]) * to_outer
                + mix["unknown"] * unknown[None, :])
    return np.where(manhattan[:, None], from_man, from_out)


# -------------------------------------------------------------------------- trip fields
#: Relative pickups per hour of day outside the window (hour 8 never drawn): weekdays, weekends.
HOURLY_WEEKDAY = np.array([2.2, 1.3, 0.9, 0.6, 0.6, 0.8, 2.1, 3.9, 0.0, 4.6, 4.5, 4.6, 4.9, 4.9, 5.0,
                           5.1, 4.5, 5.2, 6.1, 6.3, 5.7, 5.4, 5.2, 3.9])
HOURLY_WEEKEND = np.array([4.0, 3.2, 2.4, 1.7, 1.1, 0.8, 0.8, 1.2, 0.0, 2.6, 3.5, 4.2, 4.6, 4.8, 4.8,
                           4.8, 4.6, 4.9, 5.2, 5.1, 4.6, 4.4, 4.5, 4.2])
#: Relative volume of each day of December outside the window (the holidays are quieter).
DAY_VOLUME = {5: 0.98, 6: 0.88}  # Saturday, Sunday; weekdays 1.0
HOLIDAY_VOLUME = {dt.date(2019, 12, 24): 0.70, dt.date(2019, 12, 25): 0.50, dt.date(2019, 12, 31): 0.80}
LATE_DECEMBER_VOLUME = 0.78

PASSENGERS = (np.array([1, 2, 3, 4, 5, 6]), np.array([0.757, 0.131, 0.038, 0.013, 0.037, 0.024]))
PAYMENT = (np.array([1, 2, 3, 4]), np.array([0.79, 0.20, 0.007, 0.003]))
VENDOR_2_SHARE = 0.66
DETOUR = 1.3            # street distance / great-circle distance
MORNING_SPEED_MPH = 8.0


def _choice(rng: np.random.Generator, spec: tuple[np.ndarray, np.ndarray], n: int) -> np.ndarray:
    values, p = spec
    return values[np.searchsorted(np.cumsum(p) / np.sum(p), rng.random(n), side="right").clip(0, len(values) - 1)]


def _speed_median(hour: np.ndarray) -> np.ndarray:
    """Median door-to-door speed (mph) by hour: slow rush hours, fast nights."""
    by_hour = np.array([13, 14, 15, 15, 15, 14, 11, 9, MORNING_SPEED_MPH, 8.3, 8.8, 8.8, 8.6, 8.6, 8.4,
                        8.0, 7.8, 8.0, 8.5, 9.5, 10.5, 11, 11.5, 12], dtype=float)
    return by_hour[hour]


def base_trips(rng: np.random.Generator, zm: ZoneModel, day: dt.date, pu: np.ndarray, do: np.ndarray,
               second: np.ndarray) -> dict[str, np.ndarray]:
    """Clean trip records for pickups at ``second`` (of ``day``) from ``pu`` to ``do``.

    Street distance is about 1.3 x the great-circle distance between the zones' centroids
    (lognormal noise); speed is lognormal around an hourly median (8 mph in the morning rush,
    faster for long trips); the fare follows the 2019 meter ($2.50 flag drop, $2.50 per mile,
    a time component), rounded to 50 cents; surcharges are the mandated ones; card payments
    tip about 22%. Every record passes all of the appendix's cleaning rules.
    """
    n = len(pu)
    hour = second // 3600
    gc = zm.dist[pu - 1, do - 1]
    distance = np.round(np.clip(DETOUR * gc * rng.lognormal(0.0, 0.25, n), 0.1, 20.0), 2)
    speed = _speed_median(hour) * (1 + 0.6 * (1 - np.exp(-distance / 6))) * rng.lognormal(0.0, 0.3, n)
    duration = np.clip(np.round(3600 * distance / speed + rng.uniform(20, 90, n)), 60, 7200).astype(np.int64)
    airport = np.isin(pu, (132, 138)) | np.isin(do, (132, 138))
    jfk_manhattan = ((pu == 132) & zm.manhattan[do - 1]) | ((do == 132) & zm.manhattan[pu - 1])
    ratecode = np.where(jfk_manhattan & (rng.random(n) < 0.85), 2.0, 1.0)
    ratecode[(pu == 1) | (do == 1)] = 3.0
    fare = np.maximum(2.5, np.round(2 * (2.5 + 2.5 * distance + 0.25 * duration / 60)) / 2)
    fare = np.where(ratecode == 2.0, 52.0, fare)
    fare = np.where(ratecode == 3.0, np.round(2 * (20 + 2.5 * distance)) / 2, fare)
    weekday = day.weekday() < 5
    extra = np.where((hour >= 20) | (hour < 6), 0.5, np.where(weekday & (hour >= 16), 1.0, 0.0))
    payment = _choice(rng, PAYMENT, n)
    tip_rate = np.clip(rng.normal(0.22, 0.07, n), 0.0, 0.6) * (rng.random(n) > 0.08)
    tip = np.where(payment == 1, np.round(tip_rate * (fare + extra), 2), 0.0)
    tolls = np.where(airport & (rng.random(n) < 0.45), 6.12, 0.0)
    in_manhattan = zm.manhattan[pu - 1] | zm.manhattan[do - 1]
    congestion = np.where(in_manhattan, 2.5, 0.0)
    vendor = np.where(rng.random(n) < VENDOR_2_SHARE, 2, 1).astype(np.int64)
    cols = {
        "VendorID": vendor,
        "pickup_s": second.astype(np.int64),
        "duration_s": duration,
        "passenger_count": _choice(rng, PASSENGERS, n).astype(float),
        "trip_distance": distance,
        "RatecodeID": ratecode,
        "store_and_fwd_flag": (vendor == 1) & (rng.random(n) < 0.02),
        "PULocationID": pu.astype(np.int64),
        "DOLocationID": do.astype(np.int64),
        "payment_type": payment.astype(np.int64),
        "fare_amount": fare,
        "extra": extra,
        "mta_tax": np.full(n, 0.5),
        "tip_amount": tip,
        "tolls_amount": tolls,
        "improvement_surcharge": np.full(n, 0.3),
        "congestion_surcharge": congestion,
        "nulls": np.zeros(n, bool),
        "day_offset": np.zeros(n, np.int64),  # days from ``day`` (dirt: pickups outside the month)
    }
    _total(cols)
    return cols


def _total(cols: dict[str, np.ndarray], rows=slice(None)) -> None:
    parts = ("fare_amount", "extra", "mta_tax", "tip_amount", "tolls_amount", "improvement_surcharge",
             "congestion_surcharge")
    total = sum(cols[p][rows] for p in parts)
    if "total_amount" not in cols:
        cols["total_amount"] = np.zeros(len(cols["fare_amount"]))
    cols["total_amount"][rows] = np.round(total, 2)


#: Dates of pickups outside the month (dirt), with shares.
OUTSIDE_MONTH = ((dt.date(2019, 11, 30), 0.6), (dt.date(2020, 1, 1), 0.3), (dt.date(2008, 12, 31), 0.1))


def apply_dirt(rng: np.random.Generator, cols: dict[str, np.ndarray], kinds: np.ndarray, day: dt.date) -> None:
    """Spoil the rows where ``kinds`` names a kind of :data:`DIRT_MIX` (empty string: clean).

    Each kind breaks one cleaning rule; the total is recomputed where a component changes.
    """
    for kind in DIRT_MIX:
        rows = np.flatnonzero(kinds == kind)
        if len(rows):
            _DIRT[kind](rng, cols, rows, day)


def _dirt_congestion(rng, cols, rows, day):
    cols["congestion_surcharge"][rows] = np.where(rng.random(len(rows)) < 0.95, 0.0, -2.5)
    _total(cols, rows)


def _dirt_passengers(rng, cols, rows, day):
    cols["passenger_count"][rows] = 0.0


def _dirt_trip_time(rng, cols, rows, day):
    u = rng.random(len(rows))
    short = rng.integers(0, 60, len(rows))
    short = np.where(u < 0.1, -rng.integers(1, 600, len(rows)), short)  # dropoff before pickup
    long = rng.integers(7201, 86400, len(rows))
    cols["duration_s"][rows] = np.where(u < 0.85, short, long)


def _dirt_ratecode(rng, cols, rows, day):
    cols["RatecodeID"][rows] = _choice(rng, (np.array([2, 3, 4, 5, 6, 99]), np.array([0.15, 0.05, 0.05, 0.6, 0.05, 0.1])),
                                      len(rows)).astype(float)


def _dirt_distance(rng, cols, rows, day):
    u = rng.random(len(rows))
    d = cols["trip_distance"][rows]
    cols["trip_distance"][rows] = np.where(u < 0.7, 0.0, np.where(u < 0.75, -d, np.round(rng.uniform(20.01, 60), 2)))


def _dirt_mta_tax(rng, cols, rows, day):
    cols["mta_tax"][rows] = np.where(rng.random(len(rows)) < 0.8, 0.0, -0.5)
    _total(cols, rows)


def _dirt_fare(rng, cols, rows, day):
    refund = rng.random(len(rows)) < 0.5
    fare = cols["fare_amount"][rows]
    cols["fare_amount"][rows] = np.where(refund, -np.maximum(fare, 4.0), 0.0)
    cols["tip_amount"][rows] = 0.0
    _total(cols, rows)


def _dirt_nulls(rng, cols, rows, day):
    cols["nulls"][rows] = True


def _dirt_improvement(rng, cols, rows, day):
    cols["improvement_surcharge"][rows] = np.where(rng.random(len(rows)) < 0.7, 0.0, -0.3)
    _total(cols, rows)


def _dirt_outside_month(rng, cols, rows, day):
    dates = np.array([d for d, _ in OUTSIDE_MONTH])
    pick = _choice(rng, (np.arange(len(dates)), np.array([p for _, p in OUTSIDE_MONTH])), len(rows))
    cols["day_offset"][rows] = np.array([(d - day).days for d in dates])[pick]


_DIRT = {
    "congestion": _dirt_congestion, "passengers": _dirt_passengers, "trip_time": _dirt_trip_time,
    "ratecode": _dirt_ratecode, "distance": _dirt_distance, "mta_tax": _dirt_mta_tax, "fare": _dirt_fare,
    "nulls": _dirt_nulls, "improvement": _dirt_improvement, "outside_month": _dirt_outside_month,
}


# ------------------------------------------------------------------------ the month plan
#: Relative volume of the window on each day (clean rows): the table's weekdays (Monday a little
#: lower, Friday 20 December thinner before the holidays), the weekend days and 22-31 December.
TABLE_DAY_FACTOR = {0: 0.95, 1: 1.03, 2: 1.03, 3: 1.03, 4: 0.97}
DEC20 = dt.date(2019, 12, 20)
DEC20_FACTOR = 0.9
WEEKEND_FACTOR = {5: 1.2, 6: 0.8}
HOLIDAY_FACTOR = (0.5, 1.3, 1.0, 0.35, 1.0, 1.0, 0.6, 0.5, 1.1, 1.0)  # 22 ... 31 December
#: Zone 236 on 20 December: two lulls (seconds after 08:00) with no pickups, the long gaps the
#: paper sees in that day's interarrival times.
DEC20_LULLS_236 = ((1080, 1320), (2460, 2700))


def _table_day_weights() -> np.ndarray:
    return np.array([DEC20_FACTOR if d == DEC20 else TABLE_DAY_FACTOR[d.weekday()] for d in TABLE_DAYS])


@dataclass
class MonthPlan:
    """Which rows fall on which day: exact category sizes spread over the calendar."""

    table: dict[int, np.ndarray]            # zone -> pickups on each of TABLE_DAYS
    ramp: dict[int, np.ndarray]             # zone -> within-hour rate slope on each table day
    weekend: np.ndarray                     # clean rows on each WEEKEND_DAYS
    holiday: np.ndarray                     # clean rows on each HOLIDAY_DAYS
    dirty: dict[str, np.ndarray]            # kind -> rows on each day of the month (31)
    not_manhattan: np.ndarray               # rows on each day of the month
    outside_window: np.ndarray              # rows on each day of the month
    outside_window_extra: dict[dt.date, int]  # out-of-window rows dated outside the month


def _day_index(d: dt.date) -> int:
    return (d - MONTH_START).days


def plan_month(cats: Categories, rng: np.random.Generator) -> MonthPlan:
    """Spread the categories over the days of December.

    Per-zone weekday counts: a multinomial over the 15 days with probabilities proportional to
    the day's factor times a zone-day rate factor exp(s * N(0,1)); s grows as the zone's
    demand falls (0.9 / sqrt(pickups per day)), so the day means of small zones
    wander more, as the paper observes. Within the hour the rate of a zone-day is
    1 + a (t - 1/2) with a uniform in +-min(0.9, 6 / sqrt(pickups per day)).
    """
    base = _table_day_weights()
    table, ramp = {}, {}
    for z, total in cats.table.items():
        per_day = max(total / len(TABLE_DAYS), 1.0)
        s = 0.9 / np.sqrt(per_day)
        p = base * np.exp(s * rng.standard_normal(len(TABLE_DAYS)))
        table[z] = rng.multinomial(total, p / p.sum())
        slope = min(0.9, 6.0 / np.sqrt(per_day))
        ramp[z] = rng.uniform(-slope, slope, len(TABLE_DAYS))
    weekend = _largest_remainder(np.array([WEEKEND_FACTOR[d.weekday()] for d in WEEKEND_DAYS]), cats.weekend)
    holiday = _largest_remainder(np.array(HOLIDAY_FACTOR), cats.holiday)
    clean_by_day = np.zeros(MONTH_DAYS)
    clean_by_day[[_day_index(d) for d in TABLE_DAYS]] = sum(table.values())
    clean_by_day[[_day_index(d) for d in WEEKEND_DAYS]] = weekend
    clean_by_day[[_day_index(d) for d in HOLIDAY_DAYS]] = holiday
    window_p = (clean_by_day + 1.0) / (clean_by_day + 1.0).sum()
    dirty = {k: rng.multinomial(n, window_p) for k, n in cats.dirty.items()}
    not_manhattan = rng.multinomial(cats.not_manhattan, window_p)
    extra = _outside_window_extra(cats.outside_window)
    volume = np.array([_day_volume(MONTH_START + dt.timedelta(d)) for d in range(MONTH_DAYS)])
    outside = rng.multinomial(cats.outside_window - sum(extra.values()), volume / volume.sum())
    return MonthPlan(table, ramp, weekend, holiday, dirty, not_manhattan, outside, extra)


def _day_volume(d: dt.date) -> float:
    if d in HOLIDAY_VOLUME:
        return HOLIDAY_VOLUME[d]
    v = DAY_VOLUME.get(d.weekday(), 1.0)
    return v * (LATE_DECEMBER_VOLUME if d >= HOLIDAY_CUTOFF else 1.0)


#: Out-of-window rows dated outside the month, as real monthly files have a few: date ->
#: (rows, hour of their pickups). Only months with plenty of out-of-window rows get them.
OUTSIDE_WINDOW_EXTRA = {dt.date(2019, 11, 30): (14, 23), dt.date(2020, 1, 1): (9, 0),
                        dt.date(2008, 12, 31): (2, 23), dt.date(2009, 1, 1): (1, 0)}


def _outside_window_extra(outside_window: int) -> dict[dt.date, int]:
    extra = {d: n for d, (n, _) in OUTSIDE_WINDOW_EXTRA.items()}
    return extra if outside_window >= 100 * sum(extra.values()) else {}


# --------------------------------------------------------------------------- one day
PICKUP_MIX = {"manhattan": 0.875, "airport": 0.045, "outer": 0.075, "unknown": 0.005}
NOT_MANHATTAN_MIX = {"from_manhattan": 0.55, "to_manhattan": 0.25, "outer": 0.15, "unknown": 0.05}
WINDOW_START_S = WINDOW_HOUR * 3600


def _sample_ids(rng: np.random.Generator, weights: np.ndarray, n: int) -> np.ndarray:
    c = np.cumsum(weights)
    return (np.searchsorted(c / c[-1], rng.random(n), side="right").clip(0, N_IDS - 1) + 1).astype(np.int64)


def _pickups(rng: np.random.Generator, zm: ZoneModel, n: int, where: str) -> np.ndarray:
    """Pickup LocationIDs: 'manhattan', 'outer' (other boroughs and airports) or 'any'."""
    man = np.where(zm.manhattan, zm.weight, 0.0)
    outer = np.where(~zm.manhattan, zm.weight, 0.0)
    outer[263:] = 0.0
    airport = np.zeros(N_IDS)
    airport[[131, 137]] = [0.55, 0.45]
    unknown = np.zeros(N_IDS)
    unknown[[263, 264]] = [0.7, 0.3]
    parts = {"manhattan": man / man.sum(), "airport": airport, "outer": outer / outer.sum(), "unknown": unknown}
    if where == "manhattan":
        return _sample_ids(rng, parts["manhattan"], n)
    mix = dict(PICKUP_MIX)
    if where == "outer":
        mix = {"airport": mix["airport"], "outer": mix["outer"]}
    w = sum(share * parts[k] for k, share in mix.items())
    return _sample_ids(rng, w, n)


def _uniform_window_seconds(rng: np.random.Generator, n: int) -> np.ndarray:
    return WINDOW_START_S + rng.integers(0, 3600, n)


def _ramp_seconds(rng: np.random.Generator, slope: np.ndarray) -> np.ndarray:
    """Pickup seconds for a rate 1 + a (x - 1/2) on the hour x in [0, 1) (inverse CDF), truncated."""
    u = rng.random(len(slope))
    a = np.where(np.abs(slope) < 1e-9, 1e-9, slope)
    b = 1 - a / 2
    x = (-b + np.sqrt(b * b + 2 * a * u)) / a
    return WINDOW_START_S + np.minimum(np.floor(3600 * np.clip(x, 0.0, 1.0)), 3599).astype(np.int64)


def _lull_seconds(rng: np.random.Generator, n: int, lulls) -> np.ndarray:
    """Uniform pickup seconds in the hour except in the ``lulls`` (start, end) intervals."""
    x = rng.uniform(0, 3600 - sum(e - s for s, e in lulls), n)
    for s, e in sorted(lulls):
        x = np.where(x >= s, x + (e - s), x)
    return WINDOW_START_S + np.floor(x).astype(np.int64)


def _table_rows(rng, zm: ZoneModel, plan: MonthPlan, day: dt.date):
    k = TABLE_DAYS.index(day)
    zones = np.array(sorted(plan.table))
    counts = np.array([plan.table[z][k] for z in zones])
    pu = np.repeat(zones, counts)
    slope = np.repeat([plan.ramp[z][k] for z in zones], counts)
    second = _ramp_seconds(rng, slope)
    if day == DEC20:
        lull = pu == 236
        second[lull] = _lull_seconds(rng, int(lull.sum()), DEC20_LULLS_236)
    return pu, second


def _not_manhattan(rng, zm: ZoneModel, n: int) -> tuple[np.ndarray, np.ndarray]:
    kind = _choice(rng, (np.arange(4), np.array(list(NOT_MANHATTAN_MIX.values()))), n)
    pu = np.empty(n, np.int64)
    do = np.empty(n, np.int64)
    m = kind == 0
    pu[m] = _pickups(rng, zm, int(m.sum()), "manhattan")
    do[m] = zm.sample_destinations(zm.away_cdf, pu[m], rng)
    m = kind == 1
    pu[m] = _pickups(rng, zm, int(m.sum()), "outer")
    do[m] = zm.sample_destinations(zm.am_cdf, pu[m], rng)
    m = kind == 2
    pu[m] = _pickups(rng, zm, int(m.sum()), "outer")
    do[m] = zm.sample_destinations(zm.away_cdf, pu[m], rng)
    m = kind == 3
    unknown = np.where(rng.random(int(m.sum())) < 0.7, 264, 265)
    half = rng.random(int(m.sum())) < 0.5
    other = _pickups(rng, zm, int(m.sum()), "manhattan")
    pu[m] = np.where(half, unknown, other)
    do[m] = np.where(half, zm.sample_destinations(zm.day_cdf, unknown, rng), unknown)
    return pu, do


def _background_dirt(rng: np.random.Generator, n: int) -> np.ndarray:
    kinds = np.array([k for k in DIRT_MIX if k != "outside_month"])
    share = np.array([DIRT_MIX[k] for k in kinds])
    pick = _choice(rng, (np.arange(len(kinds)), share), n)
    return np.where(rng.random(n) < BACKGROUND_DIRT_RATE, kinds[pick], "")


def day_rows(seed: np.random.SeedSequence, zm: ZoneModel, plan: MonthPlan, day: dt.date) -> dict[str, np.ndarray]:
    """All rows whose (undirtied) pickup falls on ``day``, in pickup order ({} if none).

    The window's rows and the other rows draw on separate streams spawned from ``seed``, so the
    window of a month does not depend on how many out-of-window rows it has.
    """
    rng, rng_outside = (np.random.default_rng(s) for s in seed.spawn(2))
    groups: list[dict[str, np.ndarray]] = []
    category: list[np.ndarray] = []

    def add(pu, do, second, kinds, label, rng=rng):
        cols = base_trips(rng, zm, day, pu, do, second)
        apply_dirt(rng, cols, kinds, day)
        groups.append(cols)
        category.append(np.full(len(pu), label, dtype="<U12"))

    inside = MONTH_START <= day < MONTH_START + dt.timedelta(MONTH_DAYS)
    if day in TABLE_DAYS:
        pu, second = _table_rows(rng, zm, plan, day)
        add(pu, zm.sample_destinations(zm.am_cdf, pu, rng), second, np.full(len(pu), ""), "table")
    for days, counts, label in ((WEEKEND_DAYS, plan.weekend, "weekend"), (HOLIDAY_DAYS, plan.holiday, "holiday")):
        if day in days:
            n = int(counts[days.index(day)])
            pu = _pickups(rng, zm, n, "manhattan")
            add(pu, zm.sample_destinations(zm.am_cdf, pu, rng), _uniform_window_seconds(rng, n),
                np.full(n, ""), label)
    if inside:
        i = _day_index(day)
        kinds = np.concatenate([np.full(int(c[i]), k) for k, c in plan.dirty.items()])
        pu = _pickups(rng, zm, len(kinds), "manhattan")
        add(pu, zm.sample_destinations(zm.am_cdf, pu, rng), _uniform_window_seconds(rng, len(kinds)), kinds, "dirty")
        n = int(plan.not_manhattan[i])
        pu, do = _not_manhattan(rng, zm, n)
        add(pu, do, _uniform_window_seconds(rng, n), _background_dirt(rng, n), "not_manhattan")
    n = int(plan.outside_window[_day_index(day)]) if inside else plan.outside_window_extra.get(day, 0)
    if n:
        r = rng_outside
        profile = HOURLY_WEEKEND if day.weekday() >= 5 or day == dt.date(2019, 12, 25) else HOURLY_WEEKDAY
        if not inside:  # stray dates: all in one hour
            profile = np.zeros(24)
            profile[OUTSIDE_WINDOW_EXTRA[day][1]] = 1.0
        hour = _choice(r, (np.arange(24), profile), n)
        pu = _pickups(r, zm, n, "any")
        add(pu, zm.sample_destinations(zm.day_cdf, pu, r), hour * 3600 + r.integers(0, 3600, n),
            _background_dirt(r, n), "outside", rng=r)
    if not groups:
        return {}
    cols = {k: np.concatenate([g[k] for g in groups]) for k in groups[0]}
    cols["category"] = np.concatenate(category)
    # Rows moved to another date (dirt) stay filed among this day's rows, as in TLC files.
    order = np.argsort(cols["pickup_s"], kind="stable")
    return {k: v[order] for k, v in cols.items()}


# ------------------------------------------------------------------------ the parquet
ROW_GROUP_ROWS = 1 << 20


def trips_schema():
    import pyarrow as pa

    money = [(c, pa.float64()) for c in ("fare_amount", "extra", "mta_tax", "tip_amount", "tolls_amount",
                                         "improvement_surcharge", "total_amount", "congestion_surcharge",
                                         "airport_fee")]
    return pa.schema([
        ("VendorID", pa.int64()),
        ("tpep_pickup_datetime", pa.timestamp("us")),
        ("tpep_dropoff_datetime", pa.timestamp("us")),
        ("passenger_count", pa.float64()),
        ("trip_distance", pa.float64()),
        ("RatecodeID", pa.float64()),
        ("store_and_fwd_flag", pa.string()),
        ("PULocationID", pa.int64()),
        ("DOLocationID", pa.int64()),
        ("payment_type", pa.int64()),
        *money,
    ])


def _epoch_us(day: dt.date) -> int:
    return (day - dt.date(1970, 1, 1)).days * 86_400_000_000


def to_arrow(cols: dict[str, np.ndarray], day: dt.date):
    """The TLC columns of a day's rows as an Arrow table (nulls where the 'nulls' dirt is)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    null = cols["nulls"]
    mask = null if null.any() else None
    pick = _epoch_us(day) + (cols["day_offset"] * 86_400 + cols["pickup_s"]) * 1_000_000
    drop = pick + cols["duration_s"] * 1_000_000
    flag = pc.if_else(pa.array(cols["store_and_fwd_flag"], mask=mask), "Y", "N")
    arrays = [
        pa.array(cols["VendorID"], mask=mask),
        pa.array(pick.view("datetime64[us]")),
        pa.array(drop.view("datetime64[us]")),
        pa.array(cols["passenger_count"], mask=mask),
        pa.array(cols["trip_distance"]),
        pa.array(cols["RatecodeID"], mask=mask),
        flag,
        pa.array(cols["PULocationID"]),
        pa.array(cols["DOLocationID"]),
        pa.array(cols["payment_type"], mask=mask),
    ]
    for c in ("fare_amount", "extra", "mta_tax", "tip_amount", "tolls_amount", "improvement_surcharge",
              "total_amount", "congestion_surcharge"):
        arrays.append(pa.array(cols[c]))
    arrays.append(pa.nulls(len(pick), pa.float64()))
    return pa.Table.from_arrays(arrays, schema=trips_schema())


def calendar() -> list[dt.date]:
    """Days in file order: the eve of the month, December (with the 2008/2009 strays filed on
    15 December), then New Year's Day."""
    days = [MONTH_START + dt.timedelta(d) for d in range(MONTH_DAYS)]
    mid = days.index(dt.date(2019, 12, 15)) + 1
    return [dt.date(2019, 11, 30)] + days[:mid] + [dt.date(2008, 12, 31), dt.date(2009, 1, 1)] + days[mid:] + [
        dt.date(2020, 1, 1)]


@dataclass
class TripFacts:
    rows: int = 0
    top20_trips: int = 0        # table rows between distinct top-20 zones
    intrazonal_table: int = 0   # table rows with pickup zone == dropoff zone
    table_rows: int = 0
    by_category: dict | None = None


def write_trips(path: Path, zm: ZoneModel, plan: MonthPlan, seed: np.random.SeedSequence) -> TripFacts:
    """Generate the month day by day (one spawned stream per day) and write ~1M-row row groups."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    ids, _ = paper_distance_table()
    facts = TripFacts(by_category={})
    buffer: list = []
    buffered = 0
    with pq.ParquetWriter(path, trips_schema(), compression="snappy") as writer:
        days = calendar()
        for day, day_seed in zip(days, seed.spawn(len(days))):
            cols = day_rows(day_seed, zm, plan, day)
            if not cols:
                continue
            n = len(cols["pickup_s"])
            _count(facts, cols, ids)
            buffer.append(to_arrow(cols, day))
            buffered += n
            while buffered >= ROW_GROUP_ROWS:
                table = pa.concat_tables(buffer)
                writer.write_table(table.slice(0, ROW_GROUP_ROWS), row_group_size=ROW_GROUP_ROWS)
                rest = table.slice(ROW_GROUP_ROWS)
                buffer, buffered = [rest], len(rest)
        if buffered:
            writer.write_table(pa.concat_tables(buffer), row_group_size=ROW_GROUP_ROWS)
    return facts


def _count(facts: TripFacts, cols: dict[str, np.ndarray], top_ids: list[int]) -> None:
    facts.rows += len(cols["pickup_s"])
    for label in np.unique(cols["category"]):
        facts.by_category[str(label)] = facts.by_category.get(str(label), 0) + int((cols["category"] == label).sum())
    t = cols["category"] == "table"
    pu, do = cols["PULocationID"][t], cols["DOLocationID"][t]
    facts.table_rows += int(t.sum())
    facts.intrazonal_table += int((pu == do).sum())
    facts.top20_trips += int((np.isin(pu, top_ids) & np.isin(do, top_ids) & (pu != do)).sum())


# ---------------------------------------------------------------------------- generate
STREAMS = ("zones", "model", "plan", "trips")  # one spawned SeedSequence child each, in this order


def _check_args(out_dir: Path, rows: object, seed: object, year: object, month: object) -> Path:
    if (year, month) != (CALIBRATED_YEAR, CALIBRATED_MONTH):
        raise PipelineError(
            f"data.year/data.month: the sample city is calibrated to December 2019 (the paper's month) "
            f"and cannot make {year}-{month}; use data.source=tlc (download) or data.source=local for other months"
        )
    if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or rows < MIN_ROWS:
        raise PipelineError(f"data.sample_rows: expected an integer of at least {MIN_ROWS:,}, got {rows!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise PipelineError(f"seed: expected a non-negative integer, got {seed!r}")
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise PipelineError(f"{out_dir}: output directory does not exist")
    return out_dir


def generate(out_dir: Path, *, rows: int, seed: int, year: int = 2019, month: int = 12) -> dict:
    """Write ``trips.parquet``, ``taxi_zones.zip`` and ``taxi_zone_lookup.csv`` into ``out_dir``.

    ``rows`` is the month's row count (``data.sample_rows``; the paper's 6,896,317 by default),
    ``seed`` the master seed. The same arguments give byte-identical files. Returns the facts
    for the download manifest: category sizes, the funnel the cleaning stage should find, the
    geometry's residuals and the demand calibration.
    """
    out_dir = _check_args(out_dir, rows, seed, year, month)
    seeds = dict(zip(STREAMS, np.random.SeedSequence(int(seed)).spawn(len(STREAMS))))
    streams = {k: np.random.default_rng(s) for k, s in seeds.items()}
    cats = category_sizes(int(rows))

    gdf = zone_features(streams["zones"])
    write_zones(out_dir / "taxi_zones.zip", gdf)
    write_lookup(out_dir / "taxi_zone_lookup.csv")

    zm = build_zone_model(gdf, streams["model"])
    plan = plan_month(cats, streams["plan"])
    trips = write_trips(out_dir / "trips.parquet", zm, plan, seeds["trips"])
    if trips.rows != cats.rows:
        raise RuntimeError(f"sample city wrote {trips.rows} rows, planned {cats.rows}")
    return _facts(int(rows), int(seed), cats, gdf, zm, trips)


def _facts(rows: int, seed: int, cats: Categories, gdf, zm: ZoneModel, trips: TripFacts) -> dict:
    _, rec = target_positions()
    ids, D = paper_distance_table()
    lat, lon, _ = _centroids(gdf)
    idx = np.array(ids) - 1
    table_error = float(np.abs(geo.paper_distance_miles(lat[idx], lon[idx]) - D).max())
    target_lat = np.array([rec.lat[rec.ids.index(z)] for z in ids])
    target_lon = np.array([rec.lon[rec.ids.index(z)] for z in ids])
    centroid_error_ft = float(geo.haversine_miles(lat[idx], lon[idx], target_lat, target_lon).max() * FT_PER_MI)
    scale = sum(cats.table.values()) / sum(category_sizes(FULL_MONTH_ROWS).table.values())
    return {
        "generator": "pipeline.samplecity",
        "generator_version": GENERATOR_VERSION,
        "seed": seed,
        "rows": rows,
        "month": f"{CALIBRATED_YEAR}-{CALIBRATED_MONTH:02d}",
        "categories": {
            "outside_window": cats.outside_window,
            "not_manhattan": cats.not_manhattan,
            "dirty": dict(cats.dirty),
            "clean_table_weekdays": sum(cats.table.values()),
            "clean_weekend_dec1to21": cats.weekend,
            "clean_dec22to31": cats.holiday,
        },
        "expected_funnel": cats.funnel(),
        "paper_funnel": paper_funnel(),
        "geometry": {
            "embedding_residual_mi": rec.embedding_residual_mi,
            "recovered_table_residual_mi": rec.table_residual_mi,
            "sample_table_residual_mi": table_error,
            "centroid_error_ft": centroid_error_ft,
            "features": len(gdf),
            "manhattan_component_zones": len(FREE_SEEDS) + len(ids),
            "isolated_zones": list(ISOLATED),
        },
        "demand": {
            "gravity_length_mi": GRAVITY_LENGTH_MI,
            "home_attraction": HOME_ATTRACTION,
            "beta_outside_top20": zm.beta,
            "expected_top20_trips": zm.expected_top20 * scale,
            "top20_trips": trips.top20_trips,
            "expected_arrivals_10h": trips.top20_trips * 10 / TABLE_HOURS,
            "paper_arrivals_10h": 46_377,
            "intrazonal_share_weekdays": trips.intrazonal_table / max(trips.table_rows, 1),
        },
    }
