"""Evidence for the paper's facts from the authors' published files and the official TLC files.

Unlike the consistency checks of the sample city (which was built from these facts), these
tests recompute each fact from independent files: the official zone shapefile and lookup
(``../shared/data/real``), the authors' zone centroids (``../shared/paper/authors``), and the
authors' demand matrix (``paper/mean_interarrival_s_63_zones.csv``, copied from them).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from common.io import read_matrix_csv
from common.paths import PAPER_DIR
from sim.arrivals import paper_episode
from tests.helpers import SHARED, requires_real

AUTHORS = SHARED / "paper" / "authors"
requires_authors = pytest.mark.skipif(not AUTHORS.is_dir(), reason=f"{AUTHORS} absent (fresh clone)")


def published() -> pd.DataFrame:
    return pd.read_csv(PAPER_DIR / "mean_interarrival_s_63_zones.csv", index_col=0)


def paper_20_lambda() -> tuple[list[int], np.ndarray]:
    ids, _ = read_matrix_csv(PAPER_DIR / "distance_miles_20_zones.csv")
    sub = published().loc[ids, [str(i) for i in ids]].to_numpy(dtype=float)
    lam = np.where(np.isnan(sub), 0.0, 1.0 / sub)
    np.fill_diagonal(lam, 0.0)
    return ids, lam


def test_published_entries_are_whole_trip_counts_over_15_weekdays():
    m = published().to_numpy(dtype=float)
    entries = m[~np.isnan(m)]
    n = 54_000 / entries
    assert len(entries) == 1_585 and np.abs(n - np.rint(n)).max() < 1e-9 and np.rint(n).min() == 15


def test_the_papers_episode_has_46377_arrivals():
    """The paper: "the number of total passengers is 46377 within 10 hours when the initial random seed is set to 0"."""
    _, lam = paper_20_lambda()
    assert (lam > 0).sum() == 348
    assert lam.sum() * 36_000 == pytest.approx(46_682.7, abs=0.05)
    assert paper_episode(lam, 36_000).count == 46_377


@requires_real
def test_the_63_zones_are_the_connected_manhattan_zones_minus_194(tmp_path):
    from pipeline.zones import build
    from tests.realdata import LOOKUP, shapefile_zip

    table, summary, _ = build(shapefile_zip(tmp_path / "z.zip"), LOOKUP, "Manhattan", "EPSG:2263")
    connected = set(table.filter(table["in_network"])["LocationID"].to_list())
    assert len(connected) == 64
    assert set(map(int, published().index)) == connected - {194}


@requires_authors
def test_the_distance_table_is_the_swapped_haversine_of_the_authors_centroids():
    from pipeline.geo import distance_matrix_miles, paper_distance_miles

    ids, table = read_matrix_csv(PAPER_DIR / "distance_miles_20_zones.csv")
    c = pd.read_csv(AUTHORS / "zone_centroids_lonlat.csv").set_index("id").loc[ids]
    lat, lon = c["y"].to_numpy(), c["x"].to_numpy()
    assert np.abs(paper_distance_miles(lat, lon) - table).max() < 0.006
    assert np.abs(distance_matrix_miles(lat, lon) - table).max() > 1.0  # the correct distances are not the table
