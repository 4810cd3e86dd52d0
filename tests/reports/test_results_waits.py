"""The results report's observed waits to pickup beside the simulated ones (reports.report_results.observed_waits):
known answers on hand-made waits, and none for a run without them (the yellow default)."""

from __future__ import annotations

import polars as pl
import pytest

from common.contracts import waits as waits_contract
from pipeline import waits
from reports.report_results import observed_waits

# (zone, wait s) per modelling-set trip; None: a trip without an on-scene time
TRIPS = [(1, 30), (1, 90), (1, 400), (2, 120), (2, 120), (2, None), (3, 10)]
MODEL_ZONES = [1, 2, 9]  # 9: a model zone without a trip; 3: a borough zone outside the model


def hand_made() -> waits_contract.Waits:
    frame = pl.DataFrame({"PULocationID": [z for z, _ in TRIPS], waits.WAIT: [w for _, w in TRIPS]},
                         schema={"PULocationID": pl.Int64, waits.WAIT: pl.Int64})
    counts = frame.group_by("PULocationID", waits.WAIT).agg(pl.len().alias("n"))
    return waits.summarise([counts])


def metrics(ppo: float, mw: float) -> dict:
    return {"settings": {"zones": MODEL_ZONES, "model": {"source": "sample"}},
            "fleets": {"1000": {"PPO": {"avg_wait_min": ppo, "ci95": {"avg_wait_min": [ppo - 0.1, ppo + 0.1]}},
                                "MaxWeight": {"avg_wait_min": mw}}}}


def test_the_model_zones_observed_mean_and_shares_beside_each_policy():
    o = observed_waits(hand_made(), metrics(0.76, 1.52), alpha=10.0)
    mean_s = (30 + 90 + 400 + 120 + 120) / 5  # the model's zones' waits; zone 3's is the network's only
    assert o["model"].trips == 6 and o["model"].waits == 5
    assert o["observed_min"] == pytest.approx(mean_s / 60)
    assert [(b["s"], b["share"]) for b in o["below"]] == [(60, pytest.approx(1 / 5)), (300, pytest.approx(4 / 5))]
    assert o["without"] == [9] and o["n_zones"] == 3
    assert o["median_range_min"] == (pytest.approx(90 / 60), pytest.approx(120 / 60))
    assert o["network"].zones == 3 and o["network"].mean_s == pytest.approx((30 + 90 + 400 + 240 + 10) / 6)
    (fleet,) = o["fleets"]
    assert fleet["fleet"] == 1000
    rows = {r["name"]: r for r in fleet["rows"]}
    assert list(rows) == ["PPO(10)", "MaxWeight"]
    assert rows["PPO(10)"]["ratio"] == pytest.approx(0.76 / (mean_s / 60))
    assert rows["PPO(10)"]["wait_ci"] == pytest.approx(0.1) and rows["MaxWeight"]["wait_ci"] is None
    assert rows["MaxWeight"]["ratio"] == pytest.approx(2 * rows["PPO(10)"]["ratio"])
    assert o["synthetic"] is True


def test_a_run_without_observed_waits_has_no_section(tmp_path):
    path = tmp_path / "waits.json"
    waits_contract.write(path, None, "not counted on this clock")
    assert waits_contract.read(path) is None
    assert observed_waits(waits_contract.read(path), metrics(0.5, 0.6), alpha=10.0) is None


def test_model_zones_without_any_wait_give_no_ratio():
    m = metrics(0.5, 0.6)
    m["settings"]["zones"] = [9]
    o = observed_waits(hand_made(), m, alpha=10.0)
    assert o["observed_min"] is None and o["median_range_min"] is None and o["without"] == [9]
    assert all(r["ratio"] is None for r in o["fleets"][0]["rows"])
    assert [b["share"] for b in o["below"]] == [None, None]
