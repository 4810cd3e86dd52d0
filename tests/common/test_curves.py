"""The training curves' tables for ``dvc plots`` (common/contracts/curves.py), on runs written by hand."""

from __future__ import annotations

import csv
import io

from common.contracts import curves


def _rows(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text), delimiter="\t"))


def test_each_seed_is_a_series_and_maxweight_a_flat_line_across_the_checkpoints():
    # DVCLive's steps count from 0: checkpoints every 2 iterations are steps 1 and 3.
    seed0 = {"val_avg_wait_min": ([1, 3], [0.5, 0.25]), "val_evmt_miles": ([1, 3], [900.0, 800.0]),
             "elapsed_s": ([0, 1, 2, 3], [1.0, 2.0, 3.5, 4.0]),
             "episode_reward": ([0, 1, 2, 3], [-4.0, -3.0, -2.0, -1.0]), "policy_loss": ([0, 1, 2, 3], [0.1] * 4)}
    seed1 = {"val_avg_wait_min": ([1, 3], [0.75, 0.125]), "val_evmt_miles": ([1, 3], [950.0, 850.0]),
             "elapsed_s": ([0, 1, 2, 3], [1.5, 3.0, 4.5, 6.0]),
             "episode_reward": ([0, 1, 2, 3], [-5.0, -4.0, -3.0, -2.0])}
    out = curves.tables({600: {0: seed0, 1: seed1}}, {600: {"avg_wait_min": 0.3, "evmt_miles": 1000.0, "cost": 7.0}})
    assert set(out) == {"validation.tsv"} | {f"training_{c}.tsv" for c in curves.TRAINING}
    val = _rows(out["validation.tsv"])
    assert list(val[0]) == list(curves.VALIDATION)
    assert [(r["series"], r["iteration"], r["val_avg_wait_min"]) for r in val] == [
        ("seed 0", "2", "0.5"), ("seed 0", "4", "0.25"), ("seed 1", "2", "0.75"), ("seed 1", "4", "0.125"),
        # MaxWeight's level from the first checkpoint to the last
        ("MaxWeight", "2", "0.3"), ("MaxWeight", "4", "0.3")]
    assert {r["fleet"] for r in val} == {"600"} and val[-1]["val_evmt_miles"] == "1000"
    # Against wall time (a table outside DVC): each checkpoint at its run's clock, MaxWeight from the
    # earliest clock to the latest of either seed.
    clocked = _rows(curves.clock_table({600: {0: seed0, 1: seed1}}, {600: {"avg_wait_min": 0.3, "evmt_miles": 1.0}}))
    assert list(clocked[0]) == list(curves.CLOCK)
    assert [(r["series"], r["iteration"], r["elapsed_s"]) for r in clocked] == [
        ("seed 0", "2", "2"), ("seed 0", "4", "4"), ("seed 1", "2", "3"), ("seed 1", "4", "6"),
        ("MaxWeight", "2", "2"), ("MaxWeight", "4", "6")]
    reward = _rows(out["training_episode_reward.tsv"])
    assert list(reward[0]) == ["fleet", "series", "iteration", "episode_reward"]
    assert [(r["series"], r["iteration"], r["episode_reward"]) for r in reward[3:5]] == [
        ("seed 0", "4", "-1"), ("seed 1", "1", "-5")]
    loss = _rows(out["training_policy_loss.tsv"])
    assert len(loss) == 4 and {r["series"] for r in loss} == {"seed 0"}  # seed 1 logged none


def test_the_same_runs_give_the_same_bytes_and_a_fleet_without_baseline_has_no_maxweight_line():
    run = {"val_avg_wait_min": ([9], [1 / 3]), "elapsed_s": ([9], [12.25]), "episode_reward": ([9], [-1.0])}
    a = curves.tables({1000: {2: run}}, {1000: None})
    assert a == curves.tables({1000: {2: dict(run)}}, {1000: None})
    assert "MaxWeight" not in a["validation.tsv"] and "\t0.333333\t" in a["validation.tsv"]


def test_a_checkpoint_without_a_recorded_clock_has_no_row_against_wall_time():
    run = {"val_avg_wait_min": ([1, 3], [0.5, 0.25]), "elapsed_s": ([3], [8.0])}
    rows = _rows(curves.clock_table({600: {0: run}}, {600: {"avg_wait_min": 0.3, "evmt_miles": 1.0}}))
    assert [(r["series"], r["iteration"], r["elapsed_s"]) for r in rows] == [
        ("seed 0", "4", "8"), ("MaxWeight", "4", "8"), ("MaxWeight", "4", "8")]
    assert len(_rows(curves.tables({600: {0: run}}, {600: None})["validation.tsv"])) == 2
