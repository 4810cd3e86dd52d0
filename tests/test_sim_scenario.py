"""The scenario: the paper-like network, the loader's validation, fleet placement, neighbourhoods."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.errors import PipelineError
from pipeline.io import read_matrix_csv, write_matrix_csv
from sim.scenario import (
    DISTANCE_FILE,
    MODEL_FILE,
    RATE_FILE,
    TRAVEL_TIME_FILE,
    ZONES_FILE,
    load_model_dir,
    paper_like_scenario,
    write_model_dir,
)
from sim.testing import line_scenario, random_scenario
from tests.helpers import PAPER_DIR


@pytest.fixture(scope="module")
def paper():
    return paper_like_scenario()


def test_paper_like_matches_the_papers_tables(paper):
    ids, d = read_matrix_csv(PAPER_DIR / "distance_miles_20_zones.csv")
    assert paper.zone_ids == tuple(ids) and paper.n == 20
    np.testing.assert_array_equal(paper.dist, d)
    np.testing.assert_array_equal(paper.tt, np.rint(d / 10 * 3600).astype(int))
    assert paper.tt[ids.index(48), ids.index(100)] == 65  # 0.18 mi at 10 mph = 64.8 s
    assert paper.max_travel_time == round(3.73 / 10 * 3600)  # the paper's t_max = 22 min
    assert paper.expected_arrivals(36_000) == pytest.approx(46_472)
    assert (np.diag(paper.lam) == 0).all() and (paper.lam[~np.eye(20, dtype=bool)] > 0).all()


def test_paper_like_origin_shares_follow_the_demand_table(paper):
    pickups = {}
    for line in (PAPER_DIR / "zone_demand_8to9am_weekdays_dec1to21_2019.csv").read_text().splitlines()[1:]:
        zone, count = line.split(",")
        pickups[int(zone)] = float(count)
    share = np.array([pickups[z] for z in paper.zone_ids])
    np.testing.assert_allclose(paper.lam.sum(axis=1) / paper.total_rate, share / share.sum())
    # Asymmetric: the busiest pickup zone sends more passengers than it receives.
    i = paper.zone_ids.index(236)
    assert paper.lam[i].sum() > 1.5 * paper.lam[:, i].sum()


def test_model_dir_round_trip(tmp_path, paper):
    write_model_dir(paper, tmp_path / "model")
    sc = load_model_dir(tmp_path / "model", fleet=600)
    assert sc.zone_ids == paper.zone_ids and sc.fleet == 600 and sc.speed_mph == 10.0
    np.testing.assert_allclose(sc.lam, paper.lam, rtol=1e-9)
    np.testing.assert_array_equal(sc.tt, paper.tt)
    np.testing.assert_allclose(sc.dist, paper.dist)


def test_initial_fleet_is_even_with_the_remainder_first():
    sc = random_scenario(0, n=4, fleet=10)
    np.testing.assert_array_equal(sc.initial_vehicles(), [3, 3, 2, 2])
    assert sc.with_fleet(8).initial_vehicles().tolist() == [2, 2, 2, 2]
    assert sc.with_fleet(3).initial_vehicles().tolist() == [1, 1, 1, 0]


def test_neighbors_are_nearest_by_travel_time_with_deterministic_ties():
    sc = line_scenario([[0, 5, 3, 5], [5, 0, 1, 9], [3, 1, 0, 2], [5, 9, 2, 0]], fleet=4)
    # ties in t broken by d (= t / 100 here, so equal) and then by matrix order
    np.testing.assert_array_equal(sc.neighbors(2), [[2, 1], [2, 0], [1, 3], [2, 0]])
    np.testing.assert_array_equal(sc.neighbors(3)[0], [2, 1, 3])
    with pytest.raises(PipelineError, match="sim.neighbors"):
        sc.neighbors(4)


# ------------------------------------------------------------------ validation
@pytest.fixture
def model_dir(tmp_path):
    return write_model_dir(random_scenario(1, n=4), tmp_path / "m")


def _edit_matrix(path, fn):
    ids, m = read_matrix_csv(path)
    m = fn(m.copy())
    write_matrix_csv(path, ids, m, fmt="{:.10g}")


@pytest.mark.parametrize(
    "file, edit, message",
    [
        (RATE_FILE, lambda m: (m.__setitem__((0, 1), -0.1), m)[1], "negative arrival rate"),
        (RATE_FILE, lambda m: (m.__setitem__((0, 1), np.nan), m)[1], "missing \\(NaN\\)"),
        (RATE_FILE, lambda m: (m.__setitem__((1, 1), 0.5), m)[1], "lambda_ii must be 0"),
        (RATE_FILE, lambda m: m * 0, "every arrival rate is 0"),
        (TRAVEL_TIME_FILE, lambda m: (m.__setitem__((2, 3), 0), m)[1], "off the diagonal it must be >= 1"),
        (TRAVEL_TIME_FILE, lambda m: (m.__setitem__((2, 3), 10.5), m)[1], "whole seconds"),
        (TRAVEL_TIME_FILE, lambda m: (m.__setitem__((2, 3), np.inf), m)[1], "finite"),
        (TRAVEL_TIME_FILE, lambda m: (m.__setitem__((2, 2), 7), m)[1], "t_ii must be 0"),
        (DISTANCE_FILE, lambda m: (m.__setitem__((0, 2), -1), m)[1], "negative distance"),
        (DISTANCE_FILE, lambda m: (m.__setitem__((0, 2), np.nan), m)[1], "finite"),
    ],
)
def test_bad_matrices_are_errors_naming_the_file(model_dir, file, edit, message):
    _edit_matrix(model_dir / file, edit)
    with pytest.raises(PipelineError, match=message) as err:
        load_model_dir(model_dir)
    assert file in str(err.value)


def test_zone_id_mismatch_between_files(model_dir):
    ids, m = read_matrix_csv(model_dir / DISTANCE_FILE)
    write_matrix_csv(model_dir / DISTANCE_FILE, [ids[1], ids[0], *ids[2:]], m)
    with pytest.raises(PipelineError, match=f"{DISTANCE_FILE}.*do not match {ZONES_FILE}"):
        load_model_dir(model_dir)


def test_shape_mismatch_between_files(model_dir):
    ids, m = read_matrix_csv(model_dir / TRAVEL_TIME_FILE)
    write_matrix_csv(model_dir / TRAVEL_TIME_FILE, ids[:3], m[:3, :3])
    with pytest.raises(PipelineError, match=TRAVEL_TIME_FILE):
        load_model_dir(model_dir)


def test_missing_files_and_bad_metadata(model_dir, tmp_path):
    with pytest.raises(PipelineError, match="not found"):
        load_model_dir(tmp_path / "nowhere")
    (model_dir / MODEL_FILE).write_text(json.dumps({"speed_mph": -3}))
    with pytest.raises(PipelineError, match=f"{MODEL_FILE}.*speed_mph"):
        load_model_dir(model_dir)
    (model_dir / MODEL_FILE).write_text("{not json")
    with pytest.raises(PipelineError, match="not valid JSON"):
        load_model_dir(model_dir)
    (model_dir / RATE_FILE).unlink()
    with pytest.raises(PipelineError, match=f"{RATE_FILE}: file not found"):
        load_model_dir(model_dir)


def test_zones_file_problems(model_dir):
    text = (model_dir / ZONES_FILE).read_text().splitlines()
    (model_dir / ZONES_FILE).write_text("\n".join([text[0].replace("lat", "latitude"), *text[1:]]) + "\n")
    with pytest.raises(PipelineError, match=f"{ZONES_FILE}: missing column.*lat"):
        load_model_dir(model_dir)
    (model_dir / ZONES_FILE).write_text("\n".join([text[0], text[1], text[1], *text[3:]]) + "\n")
    with pytest.raises(PipelineError, match="duplicate LocationID"):
        load_model_dir(model_dir)
