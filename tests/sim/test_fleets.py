"""Fleet sizes relative to the fluid bound (eval.fleets: ["1.25x"]): resolution, params, the stages."""

from __future__ import annotations

import json

import pytest
import yaml

import config
from common.errors import UserError
from sim import evaluate
from sim import fleets as fleets_mod
from sim.scenario import write_model_dir
from tests.helpers import REPO
from tests.scenarios import line_scenario

# Two zones 100 s apart, 0.01 passengers/s each way: by Little's law 0.01 * 100 * 2 = 2 vehicles carry
# passengers on average, and the flows balance, so no empty vehicle is needed: the bound is 2 vehicles.
TWO = line_scenario([[0, 100], [100, 0]], fleet=10, lam=0.02)


def test_the_bound_of_a_hand_made_network_and_sizes_relative_to_it():
    from sim.fluid import fluid_bounds

    assert fluid_bounds(TWO.lam, TWO.tt, TWO.dist).min_fleet == pytest.approx(2.0)
    assert fleets_mod.resolve([7, "1x", "1.25x", "3.0x"], TWO) == {7: 7, "1x": 2, "1.25x": 3, "3.0x": 6}


def test_a_relative_fleet_beyond_the_cap_is_refused_saying_why():
    """The cap on vehicles held for numbers only: "1000000x" resolved to two million vehicles unchecked."""
    assert fleets_mod.resolve(["500000x"], TWO) == {"500000x": 1_000_000}
    with pytest.raises(UserError, match=r"eval.fleets: '1000000x' gives 2,000,000 vehicles \(1e\+06 times the fluid "
                                        r"bound of 2.0\); at most 1,000,000 vehicles: a decision may move every idle "
                                        r"vehicle one at a time"):
        fleets_mod.resolve(["1000000x"], TWO)


def test_two_sizes_that_become_the_same_fleet_are_an_error():
    with pytest.raises(UserError, match=r"eval.fleets: .* the same fleet twice"):
        fleets_mod.resolve([3, "1.5x"], TWO)


def _raw():
    return yaml.safe_load((REPO / "params.yaml").read_text())


def test_params_take_relative_sizes_and_reject_malformed_ones(tmp_path):
    raw = _raw()
    raw["eval"]["fleets"] = ["1.25x", 600]
    raw["sim"]["dispatch_ratio"] = {"default": 0.5, "600": 1.0, "1000": 0.5}  # one kind of key: DVC sorts them
    p = config.validate(raw)
    assert p.eval.fleets == ["1.25x", 600]
    assert p.sim.dispatch_ratio_for(663) == 0.5 and p.sim.dispatch_ratio_for(600) == 1.0
    raw["sim"]["dispatch_ratio"] = {"1.25x": 0.5, "600": 1.0}  # keyed by vehicles, never by how a fleet is written
    with pytest.raises(UserError, match="a relative fleet such as"):
        config.validate(raw)
    raw["sim"]["dispatch_ratio"] = 0.5
    for bad in ("1.25", "x", "-1x", "1.2.3x", "0x", "0.0x", "1e-7x"):
        raw["eval"]["fleets"] = [bad]
        with pytest.raises(UserError, match="eval.fleets"):
            config.validate(raw)


def test_a_relative_fleet_of_less_than_one_vehicle_is_refused_not_rounded_up_to_one():
    from sim.fleets import resolve
    from sim.fluid import fleet_bound
    from tests.scenarios import paper_like_scenario

    sc = paper_like_scenario()
    bound = fleet_bound(sc, None)
    tiny = f"{0.5 / bound:.10f}x"  # half a vehicle
    with pytest.raises(UserError, match=rf"eval.fleets: '{tiny}' gives 0.5 vehicles .* at least one vehicle"):
        resolve([tiny], sc)
    assert resolve([f"{1.5 / bound:.10f}x"], sc) == {f"{1.5 / bound:.10f}x": 2}


def test_a_relative_fleet_needs_its_own_dispatch_ratio_when_they_are_per_fleet():
    raw = _raw()
    raw["eval"]["fleets"] = ["1.25x"]
    raw["sim"]["dispatch_ratio"] = {1000: 0.5, 600: 1.0}
    with pytest.raises(UserError, match=r"sim.dispatch_ratio has no value for fleet 1.25x and no default"):
        config.validate(raw)


def test_evaluate_runs_a_relative_fleet_and_records_what_it_became(tmp_path):
    model = write_model_dir(TWO, tmp_path / "model")
    raw = _raw()
    raw["sim"].update(horizon_s=2000, neighbors=1, dispatch_ratio=0.5)
    raw["eval"].update(episodes=1, fleets=["2x", 9], policies=["MaxWeight", "None"])
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    out = tmp_path / "out"
    evaluate.main(["--params", str(tmp_path / "params.yaml"), "--model-dir", str(model), "--out", str(out)])
    met = json.loads((out / "metrics.json").read_text())
    assert sorted(met["fleets"]) == ["4", "9"]
    assert met["settings"]["fleet_sizes"] == {"2x": 4, "9": 9}
