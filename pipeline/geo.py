"""Great-circle distances, the paper's swapped distance, and zone positions from the paper's table.

Distances
---------
:func:`haversine_miles` is the correct great-circle distance on a sphere of radius
``R = 3958.8`` mi. The paper's 20-zone distance table (``distance_miles_20_zones.csv``) was
computed by the authors with latitude and longitude swapped in the haversine:
:func:`paper_distance_miles` reproduces that error (from the official zone centroids it matches
every entry of the table within the table's rounding; docs/paper.md). It is offered only to compare
with the paper; the pipeline's default is the correct distance.

Positions from the table
------------------------
With the swap, for zones close together the table is a *planar* distance in the axes

    X = R * lon,   Y = R * cos(lon0) * lat      (radians; lon0 a fixed reference longitude)

so classical multidimensional scaling of the table (:func:`embed_distance_table`) recovers
(X, Y) up to a rotation, a reflection and a translation. The table alone cannot fix those (the
sphere's curvature is far below the 2-decimal rounding), so :func:`orient_embedding` fixes them
with documented geography of Manhattan:

* the island's long axis (the street grid's avenues) has a bearing of about 29 degrees east of
  north, and the 20 Midtown zones are spread along it: the principal axis of their positions (in
  true miles) gets that bearing. Among them the Upper East Side (236, 237, 262, 263, 140, 141)
  and the Upper West Side (238, 239, 142, 143) are the north end, Union Square (234) and East
  Chelsea (68) the south end: that fixes which way is uptown;
* the Upper West Side lies west of the Upper East Side across the island's axis (Central Park
  between them): the sign of that across-axis offset fixes the reflection;
* the translation puts the zones on a few well-known landmarks (:data:`LANDMARKS`).

:func:`recover_paper_positions` chains these. Against the official zone centroids (not used
here; see ``tests/test_geo.py``, and docs/data.md for how far off they are) the recovered
positions are a fraction of a mile off. Almost all of that is orientation: the 20 zones' own
principal axis is not exactly the street grid's, and a small rotation error moves the far ends
of the cluster most.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, least_squares

from common.errors import UserError

EARTH_RADIUS_MI = 3958.8

#: Bearing of Manhattan's long axis (the avenues), degrees east of true north.
MANHATTAN_AXIS_BEARING_DEG = 29.0

#: Zones of the paper's table at the north end (Upper East Side, Upper West Side) and south end.
UPPER_EAST_SIDE = (236, 237, 262, 263, 140, 141)
UPPER_WEST_SIDE = (238, 239, 142, 143)
SOUTH_END = (234, 68)

#: Public landmark coordinates (degrees N, degrees E) of places inside zones of the paper's table,
#: used only to place the recovered shape on the map (a translation): Penn Station (zone 186),
#: Rockefeller Center (161), Gramercy Park (107), Union Square park (234) and Grand Central
#: Terminal (162). A landmark is not its zone's centroid, but the errors average out over the five.
LANDMARKS = {
    186: (40.7506, -73.9935),
    161: (40.7587, -73.9787),
    107: (40.7382, -73.9862),
    234: (40.7359, -73.9906),
    162: (40.7527, -73.9772),
}


# ------------------------------------------------------------------------- distances
def haversine_miles(lat1, lon1, lat2, lon2):
    """Great-circle distance in miles between points given in degrees (numpy broadcasting)."""
    phi1, lam1, phi2, lam2 = (np.radians(np.asarray(v, dtype=float)) for v in (lat1, lon1, lat2, lon2))
    a = np.sin((phi2 - phi1) / 2) ** 2 + np.cos(phi1) * np.cos(phi2) * np.sin((lam2 - lam1) / 2) ** 2
    return 2 * EARTH_RADIUS_MI * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def distance_matrix_miles(lat, lon) -> np.ndarray:
    """Correct great-circle distance matrix (miles) between the points ``(lat[i], lon[i])``."""
    lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
    return haversine_miles(lat[:, None], lon[:, None], lat[None, :], lon[None, :])


def paper_distance_miles(lat, lon) -> np.ndarray:
    """The paper's distance matrix: a haversine with latitude and longitude SWAPPED.

    THIS IS THE PAPER'S ERROR, reproduced on purpose: the authors passed longitude where the
    haversine expects latitude and vice versa. The result overweights east-west separations
    (by about 1/cos(40.75 deg) = 1.32) and shrinks north-south ones (by cos(-74 deg) = 0.28).
    Use it only to compare with the paper's table; :func:`distance_matrix_miles` is correct.
    """
    lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
    return haversine_miles(lon[:, None], lat[:, None], lon[None, :], lat[None, :])


# ----------------------------------------------------------------------- embedding
def _check_table(D) -> np.ndarray:
    D = np.asarray(D, dtype=float)
    if D.ndim != 2 or D.shape[0] != D.shape[1] or D.shape[0] < 3:
        raise UserError(f"distance table: expected a square matrix of at least 3 zones, got shape {D.shape}")
    if not np.all(np.isfinite(D)) or np.any(D < 0):
        raise UserError("distance table: entries must be finite and non-negative")
    if np.abs(D - D.T).max() > 1e-9 or np.abs(np.diag(D)).max() > 0:
        raise UserError("distance table: expected a symmetric matrix with a zero diagonal")
    return D


def _pairwise(coords: np.ndarray) -> np.ndarray:
    diff = coords[:, None, :] - coords[None, :, :]
    return np.sqrt((diff**2).sum(-1))


def embed_distance_table(D) -> tuple[np.ndarray, float]:
    """Planar coordinates whose Euclidean distances reproduce ``D``; and the worst error.

    Classical MDS (double-centred squared distances, top two eigenvectors) gives a starting
    point; a least-squares fit of the distances themselves then removes the bias classical MDS
    has when the table is rounded. Returns ``(coords, residual)``: ``coords`` has shape (n, 2),
    centred on the origin, in the table's unit, in an arbitrary orientation; ``residual`` is
    ``max |D_ij - ||c_i - c_j|| |``.
    """
    D = _check_table(D)
    n = len(D)
    J = np.eye(n) - 1.0 / n
    B = -0.5 * J @ (D**2) @ J
    w, V = np.linalg.eigh(B)
    top = np.argsort(w)[::-1][:2]
    x0 = V[:, top] * np.sqrt(np.maximum(w[top], 0.0))
    iu = np.triu_indices(n, 1)

    def resid(flat: np.ndarray) -> np.ndarray:
        return _pairwise(flat.reshape(n, 2))[iu] - D[iu]

    fit = least_squares(resid, x0.ravel(), method="lm", xtol=1e-12, ftol=1e-12)
    coords = fit.x.reshape(n, 2)
    coords -= coords.mean(axis=0)
    return coords, float(np.abs(resid(coords.ravel())).max())


# --------------------------------------------------------------------- orientation
@dataclass(frozen=True)
class PaperFrame:
    """The swapped-haversine plane near a reference point (lat0, lon0), in degrees.

    ``X = R * lon`` and ``Y = R * cos(lon0) * lat`` (radians): paper-plane coordinates relative to
    the reference point. Local true miles east/north are ``e = X * cos(lat0)``, ``n = Y / cos(lon0)``.
    """

    lat0: float
    lon0: float

    @property
    def to_true(self) -> np.ndarray:
        """Diagonal map from paper-plane (X, Y) offsets to true local miles (east, north)."""
        return np.diag([np.cos(np.radians(self.lat0)), 1.0 / np.cos(np.radians(self.lon0))])

    def to_paper(self, lat, lon) -> np.ndarray:
        """Latitude and longitude (degrees) to paper-plane offsets (miles)."""
        lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
        return np.c_[
            EARTH_RADIUS_MI * np.radians(lon - self.lon0),
            EARTH_RADIUS_MI * np.cos(np.radians(self.lon0)) * np.radians(lat - self.lat0),
        ]

    def to_latlon(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Paper-plane offsets (miles) to latitude and longitude in degrees."""
        lon = self.lon0 + np.degrees(xy[:, 0] / EARTH_RADIUS_MI)
        lat = self.lat0 + np.degrees(xy[:, 1] / (EARTH_RADIUS_MI * np.cos(np.radians(self.lon0))))
        return lat, lon


def _rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _index(ids: list[int], group) -> list[int]:
    missing = [z for z in group if z not in ids]
    if missing:
        raise UserError(f"distance table: zones {missing} needed to orient the embedding are missing")
    return [ids.index(z) for z in group]


def across_axis_miles(east_north: np.ndarray, bearing_deg: float = MANHATTAN_AXIS_BEARING_DEG) -> np.ndarray:
    """Signed offset across the island's axis (positive to the east side), true miles."""
    b = np.radians(bearing_deg)
    return east_north[:, 0] * np.cos(b) - east_north[:, 1] * np.sin(b)


def along_axis_miles(east_north: np.ndarray, bearing_deg: float = MANHATTAN_AXIS_BEARING_DEG) -> np.ndarray:
    """Offset along the island's axis (positive uptown), true miles."""
    b = np.radians(bearing_deg)
    return east_north[:, 0] * np.sin(b) + east_north[:, 1] * np.cos(b)


def principal_axis_bearing_deg(east_north: np.ndarray) -> float:
    """Bearing (degrees east of north, in [0, 180)) of the principal axis of points in true miles."""
    c = east_north - east_north.mean(axis=0)
    _, V = np.linalg.eigh(c.T @ c)
    a = V[:, -1]
    return float(np.degrees(np.arctan2(a[0], a[1])) % 180.0)


def elongation(east_north: np.ndarray) -> float:
    """Ratio of the principal standard deviations (>= 1) of points in true miles."""
    c = east_north - east_north.mean(axis=0)
    w = np.linalg.eigvalsh(c.T @ c)
    return float(np.sqrt(w[1] / max(w[0], 1e-300)))


def _wrap90(deg: float) -> float:
    return (deg + 90.0) % 180.0 - 90.0


def orient_embedding(coords: np.ndarray, ids: list[int], frame: PaperFrame,
                     bearing_deg: float = MANHATTAN_AXIS_BEARING_DEG) -> np.ndarray:
    """Rotate/reflect centred embedding ``coords`` into the paper plane of ``frame``.

    Rotation: once mapped to true miles, the principal axis of the zones must have the island's
    bearing, oriented so that the north-end groups (Upper East and West Side) lie uptown of the
    south end (234, 68). The paper plane is anisotropic (north-south shrunk about 3.6 times
    relative to east-west), so the angle is found numerically. Reflection: of the two mirror
    images, keep the one where the Upper West Side group lies west of (has a smaller
    across-axis coordinate than) the Upper East Side group. Returns paper-plane (X, Y) offsets,
    still centred on the zones' mean.
    """
    north = _index(ids, UPPER_EAST_SIDE + UPPER_WEST_SIDE)
    south = _index(ids, SOUTH_END)
    ues, uws = _index(ids, UPPER_EAST_SIDE), _index(ids, UPPER_WEST_SIDE)
    T = frame.to_true

    def true_at(c: np.ndarray, theta: float) -> np.ndarray:
        return (c @ _rotation(theta).T) @ T.T

    def gap(c: np.ndarray, theta: float) -> float:
        return _wrap90(principal_axis_bearing_deg(true_at(c, theta)) - bearing_deg)

    grid = np.linspace(0.0, 2 * np.pi, 721)
    best: tuple[float, np.ndarray] | None = None
    for flip in (1.0, -1.0):
        c = coords * np.array([1.0, flip])
        g = np.array([gap(c, t) for t in grid])
        # Roots where the wrapped gap crosses zero (not where it jumps by 180 degrees).
        for k in np.flatnonzero((np.sign(g[:-1]) != np.sign(g[1:])) & (np.abs(g[:-1] - g[1:]) < 90)):
            theta = brentq(lambda t, c=c: gap(c, t), grid[k], grid[k + 1], xtol=1e-13)
            true = true_at(c, theta)
            uptown = along_axis_miles(true[north], bearing_deg).mean() - along_axis_miles(true[south], bearing_deg).mean()
            west_ok = across_axis_miles(true[uws], bearing_deg).mean() < across_axis_miles(true[ues], bearing_deg).mean()
            # Spurious roots exist where the mapped cloud is nearly round and its axis is
            # meaningless; the island's zones are elongated along the axis, so keep the most
            # elongated solution.
            elong = elongation(true)
            if uptown > 0 and west_ok and (best is None or elong > best[0]):
                best = (elong, c @ _rotation(theta).T)
    if best is not None:
        return best[1]
    raise UserError("distance table: could not orient the embedding (no rotation puts the "
                        "north-end zones uptown with the Upper West Side west of the Upper East Side)")


def _landmark_translation(xy: np.ndarray, ids: list[int], frame: PaperFrame) -> np.ndarray:
    """Paper-plane offset of the reference point that puts the zones on :data:`LANDMARKS`."""
    present = [z for z in LANDMARKS if z in ids]
    if not present:
        raise UserError(f"distance table: none of the landmark zones {sorted(LANDMARKS)} is present")
    mark = frame.to_paper([LANDMARKS[z][0] for z in present], [LANDMARKS[z][1] for z in present])
    # Least squares in true miles (the paper plane weights axes unequally).
    diff = (mark - xy[[ids.index(z) for z in present]]) @ frame.to_true.T
    return np.linalg.solve(frame.to_true, diff.mean(axis=0))


@dataclass(frozen=True)
class Recovery:
    """Zone positions recovered from the paper's table, and how well they reproduce it."""

    ids: list[int]
    lat: np.ndarray
    lon: np.ndarray
    embedding_residual_mi: float  # planar embedding: max |D - embedded distance|
    table_residual_mi: float      # paper_distance_miles(lat, lon) vs the table: max abs error


#: Reference point of the paper frame: Midtown Manhattan (degrees).
MIDTOWN = (40.754, -73.984)


def recover_paper_positions(D, ids: list[int], reference: tuple[float, float] = MIDTOWN) -> Recovery:
    """Latitude/longitude of the table's zones: embed, orient, translate onto the landmarks.

    The planar model is exact to well below the table's rounding (the table's own entries are
    rounded to 0.01 mi), so no further fit with the spherical formula is needed: the returned
    ``table_residual_mi`` is measured with :func:`paper_distance_miles` itself.
    """
    D = _check_table(D)
    ids = [int(z) for z in ids]
    if len(ids) != len(D) or len(set(ids)) != len(ids):
        raise UserError("distance table: zone IDs must be distinct, one per row")
    frame = PaperFrame(*reference)
    coords, emb_res = embed_distance_table(D)
    xy = orient_embedding(coords, ids, frame)
    lat, lon = frame.to_latlon(xy + _landmark_translation(xy, ids, frame))
    table_res = float(np.abs(paper_distance_miles(lat, lon) - D).max())
    return Recovery(ids, lat, lon, emb_res, table_res)
