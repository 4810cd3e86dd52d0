"""The scenario: the demand-model contract's reader and writer, fleet placement, neighbourhoods."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.errors import UserError
from common.io import read_matrix_csv, write_matrix_csv
from common.contracts import demand_model
from common.contracts.demand_model import DISTANCE_FILE, MODEL_FILE, RATE_FILE, TRAVEL_TIME_FILE, ZONES_FILE
from sim.scenario import load_model_dir, write_model_dir
from tests.scenarios import line_scenario, paper_like_scenario, random_scenario


@pytest.fixture(scope="module")
def paper():
    return paper_like_scenario()


def test_model_dir_round_trip(tmp_path, paper):
    write_model_dir(paper, tmp_path / "model")
    sc = load_model_dir(tmp_path / "model", fleet=600)
    assert sc.zone_ids == paper.zone_ids and sc.fleet == 600 and sc.speed_mph == 10.0
    np.testing.assert_array_equal(sc.lam, paper.lam)  # the contract writes rates to full precision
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
    with pytest.raises(UserError, match="sim.neighbors"):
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
    with pytest.raises(UserError, match=message) as err:
        load_model_dir(model_dir)
    assert file in str(err.value)


def test_zone_id_mismatch_between_files(model_dir):
    ids, m = read_matrix_csv(model_dir / DISTANCE_FILE)
    write_matrix_csv(model_dir / DISTANCE_FILE, [ids[1], ids[0], *ids[2:]], m)
    with pytest.raises(UserError, match=f"{DISTANCE_FILE}.*do not match {ZONES_FILE}"):
        load_model_dir(model_dir)


def test_shape_mismatch_between_files(model_dir):
    ids, m = read_matrix_csv(model_dir / TRAVEL_TIME_FILE)
    write_matrix_csv(model_dir / TRAVEL_TIME_FILE, ids[:3], m[:3, :3])
    with pytest.raises(UserError, match=TRAVEL_TIME_FILE):
        load_model_dir(model_dir)


def test_missing_files_and_bad_metadata(model_dir, tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_model_dir(tmp_path / "nowhere")
    (model_dir / MODEL_FILE).write_text(json.dumps({"schema_version": demand_model.SCHEMA_VERSION, "speed_mph": -3}))
    with pytest.raises(UserError, match=f"{MODEL_FILE}.*speed_mph"):
        load_model_dir(model_dir)
    (model_dir / MODEL_FILE).write_text("{not json")
    with pytest.raises(UserError, match="not valid JSON"):
        load_model_dir(model_dir)
    (model_dir / RATE_FILE).unlink()
    with pytest.raises(UserError, match=f"{RATE_FILE}: file not found"):
        load_model_dir(model_dir)


def test_zones_file_problems(model_dir):
    text = (model_dir / ZONES_FILE).read_text().splitlines()
    (model_dir / ZONES_FILE).write_text("\n".join([text[0].replace("lat", "latitude"), *text[1:]]) + "\n")
    with pytest.raises(UserError, match=f"{ZONES_FILE}: missing column.*lat"):
        load_model_dir(model_dir)
    (model_dir / ZONES_FILE).write_text("\n".join([text[0], text[1], text[1], *text[3:]]) + "\n")
    with pytest.raises(UserError, match="duplicate LocationID"):
        load_model_dir(model_dir)


def test_schema_version_is_checked(model_dir):
    meta = json.loads((model_dir / MODEL_FILE).read_text())
    assert meta["schema_version"] == demand_model.SCHEMA_VERSION
    (model_dir / MODEL_FILE).write_text(json.dumps({**meta, "schema_version": 0}))
    with pytest.raises(UserError, match=f"{MODEL_FILE}: schema_version 0"):
        load_model_dir(model_dir)


def test_writer_refuses_an_invalid_model_and_keeps_the_old_one(model_dir):
    before = {f: (model_dir / f).read_bytes() for f in demand_model.FILES}
    model = demand_model.read(model_dir)
    bad = model.rate.copy()
    bad[0, 1] = -1.0
    import dataclasses

    with pytest.raises(UserError, match="negative arrival rate"):
        demand_model.write(dataclasses.replace(model, rate=bad), model_dir)
    assert {f: (model_dir / f).read_bytes() for f in demand_model.FILES} == before
    assert not [p for p in model_dir.parent.rglob("*.tmp*")]


def test_writer_and_reader_round_trip_every_field(tmp_path):
    sc = random_scenario(5, n=5)
    model = sc.to_model({"note": "round trip"})
    back = demand_model.read(demand_model.write(model, tmp_path / "m"))
    assert back.zone_ids == model.zone_ids and back.names == model.names
    np.testing.assert_array_equal(back.rate, model.rate)
    np.testing.assert_array_equal(back.travel_time, model.travel_time)
    np.testing.assert_allclose(back.distance, model.distance, atol=5e-5)
    np.testing.assert_array_equal(back.pickups, model.pickups)
    assert back.info["note"] == "round trip" and back.speed_mph == model.speed_mph


def test_rates_that_would_expect_millions_of_passengers_per_episode_are_refused_up_front():
    """A lambda of 1e6 per pair used to reach the sampler and fail there with its ValueError."""
    import dataclasses

    sc = paper_like_scenario()
    assert sc.check_horizon(36_000) == 36_000  # the paper's regime: about 46,000 passengers
    huge = dataclasses.replace(sc, lam=np.full_like(sc.lam, 1e6))
    with pytest.raises(UserError, match=r"expected passengers per 36000 s episode; at most 10,000,000") as ei:
        huge.check_horizon(36_000)
    assert "\n" not in str(ei.value)
