"""What a training run will do, read from params.yaml alone: profiles, budgets per fleet, the stages' jobs,
and ``python -m config --resolved``, which prints them from the functions the stages call."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.errors import UserError
from sim.ppo.jobs import MAIN, SCRATCH, WARM, start, sweep_jobs, train_jobs
from sim.ppo.settings import PPOConfig, config_for
from sim.schema import PPOParams, SweepView, TrainView
from tests import params as P
from tests.helpers import REPO


def ppo(changes: dict | None = None) -> PPOParams:
    return P.view(TrainView, changes).ppo


def test_a_profile_replaces_only_the_keys_it_lists_and_the_run_records_every_setting():
    base, smoke = ppo(), ppo({"ppo.profile": "smoke"}).resolved()
    listed = P.BASE["ppo"]["profiles"]["smoke"]
    for key in ("iterations", "epochs", "hidden", "validation_episodes"):
        assert getattr(smoke, key) == listed[key]
    assert (smoke.gamma, smoke.clip_coef, smoke.lr) == (base.gamma, base.clip_coef, base.lr)  # not listed: as written
    assert smoke.sweep.iterations == listed["sweep"]["iterations"] and smoke.sweep.alphas == base.sweep.alphas
    fields = {f for f in PPOConfig.__dataclass_fields__}
    assert fields - {"device"} <= set(P.BASE["ppo"])  # every setting of a run is a key of params.yaml


def test_ppo_iterations_set_as_one_number_or_per_number_of_vehicles():
    assert config_for(ppo({"ppo.iterations": 123}), 1000, device="cpu").iterations == 123
    per = ppo({"ppo.iterations": {"600": 40, "default": 9}})
    assert per.iterations == {600: 40, "default": 9}  # quoted keys read as numbers of vehicles
    assert [config_for(per, m, device="cpu").iterations for m in (600, 1000, 2128)] == [40, 9, 9]
    assert config_for(per, 600, iterations=4, device="cpu").iterations == 4  # the sweep's budgets win
    # a profile's one number replaces the mapping as a whole
    assert config_for(ppo({"ppo.profile": "smoke", "ppo.iterations": {"600": 40}}), 600, device="cpu").iterations == \
        P.BASE["ppo"]["profiles"]["smoke"]["iterations"]


@pytest.mark.parametrize("changes, message", [
    ({"ppo.iterations": {"six hundred": 3}}, "expected a number of vehicles"),
    ({"ppo.iterations": {"1.25x": 3, "default": 4}}, "a relative fleet such as"),
    ({"ppo.iterations": {"600": 0}}, "ppo.iterations"),
    ({"ppo.iterations": {"1000": 5}}, "ppo.iterations has no value for fleet 600 and no default"),
    ({"ppo.profile": "fast"}, "unknown profile 'fast'"),
    ({"ppo.profiles.smoke.gama": 0.9}, "profile 'smoke': unknown key 'gama'"),
    ({"ppo.profiles.smoke.epochs": 0}, "profile 'smoke': epochs"),
    ({"ppo.gamma": float("inf")}, "ppo.gamma"),
    ({"seed": 2**64}, "'seed'"),
])
def test_bad_ppo_values_are_one_line_errors_naming_the_key(changes, message):
    with pytest.raises(UserError, match=message) as err:
        P.view(TrainView, changes)
    assert "\n" not in str(err.value)


def test_the_train_stage_trains_every_fleet_and_seed_with_the_resolved_settings():
    params = P.view(TrainView, {"ppo.seeds": 3, "ppo.iterations": {"600": 30, "default": 70}})
    jobs = train_jobs(params, device="cpu")
    assert [(j.fleet, j.seed) for j in jobs] == [(1000, 0), (1000, 1), (1000, 2), (600, 0), (600, 1), (600, 2)]
    assert [j.config.iterations for j in jobs] == [70] * 3 + [30] * 3
    assert {j.spec.dispatch_ratio for j in jobs if j.fleet == 600} == {params.sim.dispatch_ratio_for(600)}
    assert jobs[0].out == "models/ppo/fleet_1000/seed_0" and jobs[0].live == "dvclive/train/fleet_1000/seed_0"
    assert all(j.start == SCRATCH and j.init is None for j in jobs)


def test_where_each_sweep_policy_starts_and_with_which_budget():
    assert [start(a, 10.0, "below") for a in (0.01, 1.0, 10.0, 100.0)] == [WARM, WARM, MAIN, SCRATCH]
    assert [start(a, 10.0, "all") for a in (0.01, 10.0, 1000.0)] == [WARM, MAIN, WARM]
    assert [start(a, 10.0, "none") for a in (0.01, 10.0, 1000.0)] == [SCRATCH] * 3
    view = P.view(SweepView, {"ppo.sweep.iterations": 11, "ppo.sweep.warm_iterations": 3})
    jobs = sweep_jobs(view, device="cpu")
    assert [j.config.iterations for j in jobs] == sorted((j.config.iterations for j in jobs), reverse=True)
    by_alpha = {j.alpha: j for j in jobs}
    assert 10.0 not in by_alpha  # the top-level alpha's row is the train stage's policy: nothing to train
    assert by_alpha[1.0].start == WARM and by_alpha[1.0].config.iterations == 3
    assert by_alpha[1.0].init == "models/ppo/fleet_1000/seed_0/policy.pt"
    assert by_alpha[100.0].start == SCRATCH and by_alpha[100.0].config.iterations == 11
    assert by_alpha[100.0].out == "models/sweep/alpha_100/fleet_1000/seed_0"


def test_the_sweep_policy_file_of_each_alpha():
    from sim.sweep import policy_file

    assert policy_file(10.0, 10.0, "below", 1000, 2) == Path("models/ppo/fleet_1000/seed_2/policy.pt")
    assert policy_file(10.0, 10.0, "none", 1000, 2) == Path("models/sweep/alpha_10/fleet_1000/seed_2/policy.pt")


def resolved(tmp_path, changes: dict | None = None) -> dict:
    path = P.write(tmp_path, changes)
    r = subprocess.run([sys.executable, "-m", "config", str(path), "--resolved"], cwd=tmp_path, capture_output=True,
                       text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_config_resolved_lists_every_job_as_the_stages_would_run_it(tmp_path):
    out = resolved(tmp_path, {"ppo.iterations": 123})
    train = out["train"]
    assert len(train) == len(P.BASE["eval"]["fleets"]) * P.BASE["ppo"]["seeds"]
    assert {j["iterations"] for j in train} == {123} and {j["ppo"]["iterations"] for j in train} == {123}
    assert set(train[0]["ppo"]) == set(PPOConfig.__dataclass_fields__)
    assert set(train[0]["env"]) >= {"alpha", "neighbors", "dispatch_ratio", "horizon_s"}
    assert {j["start"] for j in out["sweep"]} <= {WARM, SCRATCH} and out["sweep"]
    assert {j["iterations"] for j in out["sweep"] if j["start"] == SCRATCH} == {P.BASE["ppo"]["sweep"]["iterations"]}
    # a relative fleet before the demand model exists: its vehicles unknown, said so
    rel = resolved(tmp_path, {"eval.fleets": ["1.25x"], "ppo.sweep.warm_start": "none"})
    assert rel["train"][0]["fleet"] is None and "relative fleet" in rel["train"][0]["note"]
    assert rel["train"][0]["out"] is None, "a folder named fleet_None is not where the run will write"
