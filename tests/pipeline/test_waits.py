"""The observed wait to pickup (pipeline/waits.py, common/contracts/waits.py): known answers on a hand-made
24-column month, counted by clean on the request clock only, and read back through its contract."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.contracts import waits as contract
from common.errors import UserError
from pipeline import clean, waits
from pipeline.clean import MonthFile, run_months
from pipeline.fhvhv import LAYOUT_24
from pipeline.schema import DemandParams
from tests import params as P
from tests.fhvhvfixtures import D, trip24, write
from tests.tlcfixtures import write_lookup

REQUEST = DemandParams(bins=[["08:00", "09:00"]], arrival_time="request")
PICKUP = DemandParams(bins=[["08:00", "09:00"]], arrival_time="pickup")


def at(minute: int, second: int = 0):
    return D(2019, 12, 2, 8, minute, second)


# Requested 08:10 unless said: the waits, by hand, of the modelling set's trips (Monday 2 December 2019).
ROWS = [
    trip24(),                                                            # 236: 08:10 -> 08:14, 240 s
    trip24(on_scene_datetime=at(11)),                                    # 236: 60 s
    trip24(on_scene_datetime=at(12)),                                    # 236: 120 s
    trip24(request_datetime=at(4), on_scene_datetime=at(14)),            # 236: 600 s
    trip24(on_scene_datetime=None),                                      # 236: a trip without an on-scene time
    trip24(PULocationID=237, DOLocationID=236, on_scene_datetime=at(10, 30)),   # 237: 30 s
    trip24(PULocationID=237, DOLocationID=236, on_scene_datetime=at(11, 30)),   # 237: 90 s
    trip24(PULocationID=237, DOLocationID=236, on_scene_datetime=at(15)),       # 237: 300 s
    trip24(PULocationID=237, DOLocationID=236, on_scene_datetime=at(9)),        # 237: on scene before the request
    trip24(PULocationID=161, request_datetime=at(1), on_scene_datetime=at(34, 20),
           pickup_datetime=at(35), dropoff_datetime=at(47)),             # 161: 2,000 s, beyond the histogram
    # not in the modelling set, so not counted: a Saturday, and a request before the window
    trip24(request_datetime=D(2019, 12, 7, 8, 10), on_scene_datetime=D(2019, 12, 7, 8, 11),
           pickup_datetime=D(2019, 12, 7, 8, 15), dropoff_datetime=D(2019, 12, 7, 8, 27)),
    trip24(request_datetime=D(2019, 12, 2, 7, 50), on_scene_datetime=D(2019, 12, 2, 7, 51)),
]


def counted(tmp_path, demand=REQUEST, months=1):
    tmp_path.mkdir(exist_ok=True)
    files = []
    for k in range(months):
        path = write(tmp_path / f"m{k}.parquet", ROWS, LAYOUT_24)
        files.append(MonthFile(2019, 12, path, str(path)))
    found: list = []
    run_months(P.section("clean"), "Manhattan", files, write_lookup(tmp_path / "l.csv"), demand=demand,
               service="fhvhv", wait_counts=found)
    return found


def test_the_waits_per_zone_are_the_hand_counts(tmp_path):
    w = waits.summarise(counted(tmp_path))
    by = {z.location_id: z for z in w.zones}
    assert sorted(by) == [161, 236, 237]
    z = by[236]  # 60, 120, 240, 600: median (120 + 240) / 2; 90th percentile 240 + 0.7 (600 - 240)
    assert (z.trips, z.waits, z.mean_s) == (5, 4, 255.0)
    assert z.median_s == 180.0 and z.p90_s == pytest.approx(492.0)
    assert z.quantiles_s == pytest.approx((78.0, 105.0, 180.0, 330.0, 492.0))  # 10th: 60 + 0.3 x 60
    z = by[237]  # 30, 90, 300 (the on-scene before the request has no wait)
    assert (z.trips, z.waits, z.mean_s, z.median_s) == (4, 3, 140.0, 90.0) and z.p90_s == pytest.approx(258.0)
    assert by[161].median_s == 2000.0 and by[161].histogram[-1] == 1  # the last bin: half an hour and more
    hist = by[236].histogram  # 30-second bins: 60 and 120 s in bins 2 and 4, 240 s in 8, 600 s in 20
    assert [k for k, n in enumerate(hist) if n] == [2, 4, 8, 20] and len(hist) == contract.N_BINS


def test_the_quantiles_are_numpys(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.integers(1, 900, 501)
    values, counts = np.unique(x, return_counts=True)
    assert waits.quantiles(values, counts) == pytest.approx(tuple(np.quantile(x, contract.QUANTILES)))


def test_months_add_up_and_zones_add_up(tmp_path):
    one, two = (waits.summarise(counted(tmp_path / str(k), months=k)) for k in (1, 2))
    for a, b in zip(one.zones, two.zones):
        assert (2 * a.trips, 2 * a.waits, a.median_s, a.mean_s) == (b.trips, b.waits, b.median_s, b.mean_s)
        assert tuple(2 * n for n in a.histogram) == b.histogram
    both = one.of([236, 237, 999])
    assert (both.zones, both.trips, both.waits) == (2, 9, 7) and both.mean_s == pytest.approx((1020 + 420) / 7)
    assert sum(both.histogram) == 7


def test_the_pickup_clock_counts_no_waits(tmp_path):
    assert counted(tmp_path, demand=PICKUP) == []


def test_the_document_reads_back_and_says_why_when_there_is_none(tmp_path):
    w = waits.summarise(counted(tmp_path))
    contract.write(tmp_path / "w.json", w)
    assert contract.read(tmp_path / "w.json") == w
    contract.write(tmp_path / "none.json", None, clean.NO_WAITS)
    assert contract.read(tmp_path / "none.json") is None
    doc = json.loads((tmp_path / "none.json").read_text())
    assert doc == {"available": False, "why": clean.NO_WAITS}


@pytest.mark.parametrize("doc, message", [
    ([], "expected a JSON object with 'available'"),
    ({"available": True, "quantiles": [0.5], "bin_s": 30, "max_s": 1800, "zones": []}, "quantiles \\[0.5\\]"),
    ({"available": True, "quantiles": list(contract.QUANTILES), "bin_s": 30, "max_s": 1800,
      "zones": [{"LocationID": 1}]}, "a zone's entry is not"),
    ({"available": True, "quantiles": list(contract.QUANTILES), "bin_s": 30, "max_s": 1800,
      "zones": [{"LocationID": 1, "trips": 1, "waits": 1, "mean_s": 5.0, "quantiles_s": [5.0] * 5,
                 "histogram": [0] * 3}]}, "zone 1: 1 waits of 1 trips, histogram of 3 bins"),
])
def test_a_bad_document_is_one_line_naming_the_file(tmp_path, doc, message):
    path = tmp_path / "waits.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(UserError, match=message) as ei:
        contract.read(path)
    assert str(ei.value).startswith(str(path)) and "\n" not in str(ei.value)
