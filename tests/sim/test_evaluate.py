"""The evaluate stage end to end on a tiny demand model: schema, tables, determinism, PPO hook."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from common import paper
from common.contracts import evaluation as contract
from common.errors import UserError
from sim import evaluate
from sim.scenario import write_model_dir
from tests.scenarios import random_scenario
from tests import params as P
from tests.helpers import REPO

POLICY_KEYS = {
    "avg_wait_min", "total_wait_min", "rebalance_trips", "evmt_miles", "avg_evmt_per_trip", "rel_cost_wait",
    "rel_evmt", "arrivals", "served", "waiting_at_end", "ci95",
}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    model = write_model_dir(random_scenario(31, n=5, rate=0.4, max_tt=300), root / "model")
    # ppo.sweep.fleet is null: the sweep's fleet is the first of eval.fleets, 90
    params = P.write(root, {"sim.horizon_s": 3000, "sim.neighbors": 3, "sim.dispatch_ratio": {"90": 0.5, "60": 1.0},
                            "eval.episodes": 3, "eval.fleets": [90, 60], "ppo.seeds": 2,
                            "eval.policies": ["MaxWeight", "BackPressure", "Proportional", "CostSensitive", "None"],
                            "ray.workers": 1})  # in this process: these tests need no Ray (tests/sim/test_fanout.py does)
    return root, model, params


def _run(setup, out, *extra):
    _, model, params = setup
    evaluate.main(["--params", str(params), "--model-dir", str(model), "--out", str(out), *extra])
    return json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def result(setup):
    out = setup[0] / "out"
    return out, _run(setup, out)


def test_metrics_schema(result):
    _, met = result
    assert list(met["fleets"]) == ["90", "60"]
    for fleet, entry in met["fleets"].items():
        assert list(entry) == ["MaxWeight", "BackPressure", "Proportional", "CostSensitive", "None"]
        for name, m in entry.items():
            assert POLICY_KEYS <= set(m), (fleet, name)
            assert m["episodes"] == 3
            lo, hi = m["ci95"]["avg_wait_min"]
            assert lo <= m["avg_wait_min"] <= hi
        assert entry["MaxWeight"]["rel_cost_wait"] == 1.0 and entry["MaxWeight"]["rel_evmt"] == 1.0
        assert entry["None"]["rebalance_trips"] == 0 and entry["None"]["rel_evmt"] == 0.0
        assert "solver" in entry["CostSensitive"] and entry["CostSensitive"]["solver"]["failed"] == 0
        # common random numbers: every policy and fleet sees the same arrivals
        assert len({m["arrivals"] for m in entry.values()}) == 1
        for m in entry.values():
            assert m["arrivals"] == pytest.approx(m["served"] + m["waiting_at_end"])
    assert met["fleets"]["60"]["None"]["avg_wait_min"] > met["fleets"]["90"]["MaxWeight"]["avg_wait_min"] > 0
    assert met["settings"]["episodes"] == 3 and met["settings"]["horizon_s"] == 3000


def test_tables_carry_the_papers_numbers(result):
    out, met = result
    rows = list(csv.DictReader((out / "tables" / "fleet_90.csv").open()))
    by = {r["algorithm"]: r for r in rows}
    assert float(by["None"]["avg_wait_min"]) == pytest.approx(met["fleets"]["90"]["None"]["avg_wait_min"], abs=0.01)
    assert all(r["avg_wait_min_paper"] == "" for r in rows)  # the paper has no fleet of 90
    assert "| MaxWeight |" in (out / "tables" / "fleet_90.md").read_text()
    # the paper's columns, as the stage writes them for fleets 1000 and 600
    for fleet, mw_wait, ppo_wait in ((1000, "0.56", "0.36"), (600, "4.29", "1.79")):
        text = contract.table_csv(met["fleets"]["90"], paper.table(fleet, 10.0), 10.0)
        by = {r["algorithm"]: r for r in csv.DictReader(io.StringIO(text))}
        assert by["MaxWeight"]["avg_wait_min_paper"] == mw_wait
        assert by["PPO (alpha=10)"]["avg_wait_min_paper"] == ppo_wait and by["PPO (alpha=10)"]["avg_wait_min"] == ""
        assert by["MaxWeight"]["avg_wait_min"] == f"{met['fleets']['90']['MaxWeight']['avg_wait_min']:.2f}"
    text = contract.table_csv(met["fleets"]["90"], paper.table(1000, 100.0), 100.0)
    assert {r["algorithm"]: r for r in csv.DictReader(io.StringIO(text))}["PPO (alpha=100)"]["rebalance_trips_paper"] == "18437"
    md = contract.table_markdown(met["fleets"]["90"], paper.table(1000, 10.0), 1000, 10.0, 3)
    assert "| CostSensitive |" in md and "37197" in md and "+-" in md


def test_episode_rows_and_sample_paths(result, setup):
    out, met = result
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 2 * 5 * 3
    mean = np.mean([float(r["avg_wait_min"]) for r in rows if r["fleet"] == "60" and r["policy"] == "Proportional"])
    assert mean == pytest.approx(met["fleets"]["60"]["Proportional"]["avg_wait_min"], abs=1e-6)
    with np.load(out / "sample_paths.npz") as z:
        assert z["p/60/MaxWeight"].shape == (30, 5) and z["decision_t"][-1] == 2900
        assert z["zone_ids"].tolist() == [1, 2, 3, 4, 5]


def test_same_inputs_same_bytes(result, setup):
    out, _ = result
    again = setup[0] / "again"
    _run(setup, again)
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert len(files) == 4 + 4  # metrics, summary, episodes, sample paths; two tables per fleet
    for f in files:
        assert (out / f).read_bytes() == (again / f).read_bytes(), f


def test_overrides_and_a_trained_ppo_policy(setup):
    import dataclasses

    from common.params import load
    from sim.ppo.settings import spec_for
    from sim.scenario import load_model_dir
    from sim.schema import TrainView
    from tests.sim.test_ppo import SMOKE, train

    root, model, params_file = setup
    params = load(TrainView, params_file)
    scenario = load_model_dir(model, fleet=60)
    spec = spec_for(params, 60)
    assert spec.dispatch_ratio == 1.0  # the fleet's own entry of a per-fleet dispatch_ratio
    for seed in (0, 1):  # ppo.seeds = 2: the top-level seed (0), then 1
        train(scenario, spec, dataclasses.replace(SMOKE, iterations=1),
              root / "models" / "ppo" / "fleet_60" / f"seed_{seed}", seed=seed, log=lambda m: None)
    out = setup[0] / "ppo"
    met = _run(setup, out, "--fleets", "60", "--episodes", "2", "--policies", "MaxWeight", "PPO",
               "--models-dir", str(root / "models"))
    m = met["fleets"]["60"]
    assert list(m) == ["MaxWeight", "PPO"] and m["PPO"]["episodes"] == 2
    assert m["PPO"]["arrivals"] == m["MaxWeight"]["arrivals"]  # the same passengers
    assert [s["seed"] for s in m["PPO"]["seeds"]] == [0, 1] and met["settings"]["training_seeds"] == [0, 1]
    assert m["PPO"]["seeds"][0]["evmt_miles"] != m["PPO"]["seeds"][1]["evmt_miles"]  # two different policies
    assert m["PPO"]["evmt_miles"] == pytest.approx(np.mean([s["evmt_miles"] for s in m["PPO"]["seeds"]]), abs=2e-6)
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert sorted({(r["policy"], r["seed"]) for r in rows}) == [("MaxWeight", ""), ("PPO", "0"), ("PPO", "1")]
    assert sorted(p.name for p in (out / "tables").iterdir()) == ["fleet_60.csv", "fleet_60.md"]
    assert "| PPO (alpha=10) |" in (out / "tables" / "fleet_60.md").read_text()
    with pytest.raises(UserError, match="no trained PPO policy for fleet 90"):
        _run(setup, root / "no_ppo", "--fleets", "90", "--policies", "PPO", "--models-dir", str(root / "models"))


def test_bad_input_is_a_clear_error_and_writes_nothing(setup):
    root = setup[0]
    with pytest.raises(UserError, match="eval.policies"):
        _run(setup, root / "bad1", "--policies", "Foo")
    raw = yaml.safe_load(setup[2].read_text())
    raw["sim"]["neighbors"] = 15  # > n - 1 = 4 zones' worth
    (root / "k15.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    with pytest.raises(UserError, match="sim.neighbors"):
        _run(setup, root / "bad2", "--params", str(root / "k15.yaml"), "--policies", "MaxWeight")
    with pytest.raises(UserError, match="not found"):
        evaluate.main(["--params", str(setup[2]), "--model-dir", str(root / "nowhere"), "--out", str(root / "bad3")])
    assert not any((root / d).exists() for d in ("bad1", "bad2", "bad3"))


def test_command_line_exit_status(setup):
    root, _, params = setup
    proc = subprocess.run(  # noqa: PLW1510 (the exit status is what is tested)
        [sys.executable, "-m", "sim.evaluate", "--params", str(params), "--model-dir", str(root / "missing")],
        cwd=REPO, capture_output=True, text=True,
    )
    assert proc.returncode == 2 and "error:" in proc.stderr and "missing" in proc.stderr


def test_paper_episode_and_the_other_network(setup, result):
    """Every policy also runs the paper's own episode; with --alt-model-dir the benchmarks run on the other network."""
    import dataclasses

    from sim.arrivals import paper_episode
    from sim.scenario import load_model_dir

    root, model, _ = setup
    _, met = result
    sc = load_model_dir(model)
    expected = paper_episode(sc.lam, 3000).count
    for fleet in ("90", "60"):
        pe = {name: m["paper_episode"] for name, m in met["fleets"][fleet].items()}
        assert {p["arrivals"] for p in pe.values()} == {expected}
        assert pe["MaxWeight"]["rel_cost_wait"] == 1.0 and pe["None"]["rebalance_trips"] == 0
    assert met["other_network"] is None
    alt = write_model_dir(dataclasses.replace(sc, dist=sc.dist * 2.0), root / "alt")
    out = root / "with_alt"
    met2 = _run(setup, out, "--alt-model-dir", str(alt), "--fleets", "60", "--policies", "MaxWeight", "None")
    other = met2["other_network"]["fleets"]["60"]
    assert list(other) == ["MaxWeight", "None"]
    assert other["MaxWeight"]["arrivals"] == met2["fleets"]["60"]["MaxWeight"]["arrivals"]  # the same passengers
    assert other["MaxWeight"]["avg_evmt_per_trip"] > met2["fleets"]["60"]["MaxWeight"]["avg_evmt_per_trip"]


def test_the_evaluation_names_the_service_and_clock_of_a_model_that_is_not_the_default(tmp_path):
    """metrics.json's model settings name the service and arrival clock of the trips (High Volume FHV on the
    request clock), and a yellow model on the pickup clock (the paper's) adds nothing: its metrics stay as they were."""
    from common.contracts import demand_model
    from sim.evaluate import model_settings
    from sim.scenario import Scenario, write_model_dir
    from tests.scenarios import random_scenario

    model = demand_model.read(write_model_dir(random_scenario(3, n=3), tmp_path / "model"))
    sc = Scenario.from_model(model)
    assert not {"service", "arrival_time", "layouts"} & set(model_settings(model, sc, 1000))
    model.info.update(service="fhvhv", arrival_time="request", layouts={"2019-12": "24-column"})
    got = model_settings(model, sc, 1000)
    assert (got["service"], got["arrival_time"], got["layouts"]) == ("fhvhv", "request", {"2019-12": "24-column"})
