"""The params that make the whole network (fit.top_zones: all) run as the 20 zones do.

The neighbourhood's capped form (the authors' k = 30, capped at n - 1), a dispatch ratio for the
fleets a mapping does not list, the sweep's fleet following eval.fleets, and cross-section errors
that name the keys without quoting the whole params file.
"""

from __future__ import annotations

import copy

import pytest
import yaml

import config
from common.errors import UserError
from tests.helpers import REPO
from tests.scenarios import line_scenario

RAW = yaml.safe_load((REPO / "params.yaml").read_text())


def _params(**changes):
    raw = copy.deepcopy(RAW)
    for path, value in changes.items():
        *head, last = path.split("__")
        node = raw
        for part in head:
            node = node[part]
        node[last] = value
    return config.validate(raw)


def _ring(n: int):
    """n zones on a line, 100 s apart (travel times grow with the index distance)."""
    tt = [[100 * abs(i - j) for j in range(n)] for i in range(n)]
    return line_scenario(tt, fleet=10, lam=0.01)


@pytest.mark.parametrize("spec, n, k", [("min(30, n-1)", 20, 19), ("min(30, n-1)", 64, 30),
                                       ("min(5,n - 1)", 4, 3), ("all", 64, 63), (7, 64, 7)])
def test_the_capped_neighbourhood_is_k_up_to_n_minus_1(spec, n, k):
    sc = _ring(n)
    assert sc.neighbor_count(spec) == k
    assert sc.neighbors(spec).shape == (n, k)


def test_the_default_neighbourhood_is_the_authors_capped_30():
    assert _params().sim.neighbors == "min(30, n-1)"
    for bad in ("min(0, n-1)", "min(30, n)", "max(30, n-1)", "thirty"):
        with pytest.raises(UserError, match="'sim.neighbors'"):
            _params(sim__neighbors=bad)
    # a plain number above the 20 zones is still an error; the capped form never is
    with pytest.raises(UserError, match=r"sim.neighbors \(25\) must be at most fit.top_zones - 1 \(19\)"):
        _params(sim__neighbors=25)
    assert _params(sim__neighbors="min(25, n-1)").sim.neighbors == "min(25, n-1)"


def test_a_dispatch_ratio_mapping_serves_unlisted_fleets_from_its_default():
    p = _params(eval__fleets=["1.25x"], sim__dispatch_ratio={"1000": 0.5, "600": 1.0, "default": 0.75})
    assert p.sim.dispatch_ratio_for(2128) == 0.75
    assert p.sim.dispatch_ratio_for(600) == 1.0
    assert p.sim.dispatch_ratio_for(1000) == 0.5
    assert _params().sim.dispatch_ratio_for(2128) == 0.5  # the repository's default entry


def test_number_and_text_keys_together_are_refused_before_dvc_cannot_sort_them(tmp_path):
    raw = copy.deepcopy(RAW)
    raw["sim"]["dispatch_ratio"] = {1000: 0.5, 600: 1.0, "default": 0.5}
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(UserError, match=r"'sim.dispatch_ratio': mixes number and text keys.*quote every key"):
        config.load(path)
    raw["sim"]["dispatch_ratio"] = {1000: 0.5, 600: 1.0}
    path.write_text(yaml.safe_dump(raw))
    assert config.load(path).sim.dispatch_ratio == {1000: 0.5, 600: 1.0}
    # the parsed params, dumped and validated again (sim.evaluate's overrides), hold numbers and "default"
    again = config.validate(config.load().model_dump(mode="python"))
    assert again.sim.dispatch_ratio == {1000: 0.5, 600: 1.0, "default": 0.5}


def test_a_missing_dispatch_ratio_is_one_line_naming_the_key_not_the_whole_file():
    with pytest.raises(UserError) as err:
        _params(eval__fleets=["1.25x"], sim__dispatch_ratio={1000: 0.5, 600: 1.0})
    msg = str(err.value)
    assert "sim.dispatch_ratio has no value for fleet 1.25x and no default" in msg
    assert "\n" not in msg and "'borough'" not in msg and len(msg) < 300, msg


def _sweep_fleet(**changes):
    from sim.schema import sweep_fleet

    p = _params(**changes)
    return sweep_fleet(p.eval, p.ppo)


def test_the_sweep_fleet_follows_eval_fleets_unless_given():
    assert _sweep_fleet() == 1000  # the default run's sweep fleet
    assert _sweep_fleet(eval__fleets=["1.25x"]) == "1.25x"
    assert _sweep_fleet(eval__fleets=["1.25x"], ppo__sweep__fleet=600, ppo__sweep__warm_start="none") == 600


def test_a_sweep_that_starts_from_the_train_stages_policy_needs_its_fleet_and_seeds():
    with pytest.raises(UserError, match=r"ppo.sweep.fleet \(600\) is not among eval.fleets \(1.25x\)"):
        _params(eval__fleets=["1.25x"], ppo__sweep__fleet=600)
    with pytest.raises(UserError, match=r"ppo.sweep.seeds \(4\) is more than ppo.seeds \(3\)"):
        _params(ppo__seeds=3, ppo__sweep__seeds=4)
    # Every alpha above the top-level one trains from scratch with "below": nothing starts from the train stage.
    assert _sweep_fleet(eval__fleets=["1.25x"], ppo__sweep__fleet=600, ppo__sweep__alphas=[100.0, 1000.0]) == 600
    with pytest.raises(UserError, match="ppo.sweep.fleet"):
        _params(eval__fleets=["1.25x"], ppo__sweep__fleet=600, ppo__sweep__alphas=[100.0], ppo__sweep__warm_start="all")
    assert _params(ppo__sweep__seeds=4, ppo__sweep__warm_start="none").ppo.sweep.seeds == 4
