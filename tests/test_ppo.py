"""PPO: advantage estimates by hand, a small-budget training run, resume after a kill."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
import yaml

from sim.agent import Agent, RunningMeanStd, load_checkpoint
from sim.policies.ppo import PPO
from sim.train import EnvSpec, PPOConfig, gae, train
from sim.policies import Policy, PolicyConfig
from sim.policies.registry import make_policy
from sim.scenario import write_model_dir
from tests.scenarios import random_scenario
from tests.helpers import REPO

SPEC = EnvSpec(alpha=10.0, neighbors=2, dispatch_ratio=0.5, rebalance_interval=100, horizon_s=1000,
               obs_due_intervals=2, evmt_unit="miles", queue_weights="none")
SMOKE = PPOConfig.from_profile("smoke", iterations=3)


def test_gae_known_answer_with_truncation_bootstrap():
    gamma, lam = 0.9, 0.5
    r = np.array([[1.0], [2.0], [3.0]])
    v = np.array([[0.5], [1.0], [1.5]])
    v_final = 4.0  # V(final observation) at the truncated last step
    next_v = np.array([[1.0], [1.5], [v_final]])
    ended = np.array([[0.0], [0.0], [1.0]])
    adv, ret = gae(r, v, next_v, np.zeros_like(r), ended, gamma, lam)
    d2 = 3.0 + 0.9 * 4.0 - 1.5          # 5.1: bootstrapped, not zero, at truncation
    d1 = 2.0 + 0.9 * 1.5 - 1.0          # 2.35
    d0 = 1.0 + 0.9 * 1.0 - 0.5          # 1.4
    a2, a1 = d2, d1 + 0.45 * d2
    a0 = d0 + 0.45 * a1
    assert np.allclose(adv[:, 0], [a0, a1, a2])
    assert np.allclose(ret, adv + v)
    # Termination instead: no bootstrap at the last step.
    adv_t, _ = gae(r, v, next_v, ended, ended, gamma, lam)
    assert adv_t[2, 0] == pytest.approx(3.0 - 1.5)


def test_gae_does_not_cross_episode_boundaries():
    r = np.array([[1.0, 1.0], [1.0, 1.0]])
    v = np.zeros((2, 2))
    next_v = np.array([[2.0, 2.0], [3.0, 3.0]])
    ended = np.array([[1.0, 0.0], [1.0, 1.0]])  # env 0's first step ends an episode (truncated)
    adv, _ = gae(r, v, next_v, np.zeros_like(r), ended, 1.0, 1.0)
    assert adv[0, 0] == pytest.approx(1.0 + 2.0)            # its own bootstrap only
    assert adv[0, 1] == pytest.approx((1.0 + 2.0) + (1.0 + 3.0))


def test_running_mean_std_matches_numpy():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=(1000, 4))
    rms = RunningMeanStd((4,))
    for chunk in np.split(x, 10):
        rms.update(chunk)
    assert np.allclose(rms.mean, x.mean(0), atol=1e-3) and np.allclose(rms.var, x.var(0), rtol=1e-3)


def test_agent_sampling_matches_its_distribution():
    torch.manual_seed(0)
    agent = Agent(6, n_nodes=2, n_choices=3, hidden=8)
    with torch.no_grad():
        agent.actor[-1].bias.copy_(torch.tensor([2.0, 0.0, -1.0, 0.0, 0.0, 0.0]))
    obs = torch.zeros(20_000, 6)
    gen = torch.Generator().manual_seed(1)
    a, logp, ent, _ = agent.act(obs, generator=gen)
    p = torch.softmax(agent.logits(obs[:1])[0, 0], -1).detach().numpy()
    freq = np.bincount(a[:, 0].numpy(), minlength=3) / len(a)
    assert np.allclose(freq, p, atol=0.01)
    _, logp2, _, _ = agent.act(obs[:5], a[:5])
    assert torch.allclose(logp[:5], logp2)


@pytest.fixture(scope="module")
def scenario():
    return random_scenario(3, n=4, fleet=40, max_tt=300, rate=0.05)


def weights(path):
    return load_checkpoint(path)["agent"]


def test_smoke_training_writes_loadable_policy(tmp_path, scenario):
    summary = train(scenario, SPEC, SMOKE, tmp_path, seed=0, log=lambda m: None)
    assert summary["finished"] and summary["state"]["iteration"] == 3
    assert summary["state"]["decisions"] == 3 * SMOKE.episodes_per_iteration * 10
    for name in ("policy.pt", "checkpoint.pt"):
        blob = torch.load(tmp_path / name, weights_only=True)  # plain tensors and values only
        assert "agent" in blob
    info = json.loads((tmp_path / "summary.json").read_text())
    assert info["baseline"]["evmt_miles"] >= 0
    fleet_dir = tmp_path / "models" / "ppo" / f"fleet_{scenario.fleet}" / "seed_0"
    fleet_dir.mkdir(parents=True)
    (fleet_dir / "policy.pt").write_bytes((tmp_path / "policy.pt").read_bytes())
    policy = make_policy("PPO", scenario, PolicyConfig(models_dir=str(tmp_path / "models")))
    assert isinstance(policy, PPO) and isinstance(policy, Policy)
    from sim.runner import run_episodes
    from sim.arrivals import episode_seed_sequence, sample_episode

    arr = [sample_episode(scenario.lam, SPEC.horizon_s, episode_seed_sequence(0, e)) for e in range(2)]
    res = run_episodes(scenario, policy, arr, SPEC.horizon_s, SPEC.rebalance_interval, due_intervals=2)
    assert [r.arrivals for r in res] == [len(a.time) for a in arr]


def test_training_is_deterministic_and_resumes_exactly(tmp_path, scenario):
    a, b = tmp_path / "a", tmp_path / "b"
    train(scenario, SPEC, SMOKE, a, seed=0, log=lambda m: None)
    logs = []
    part = train(scenario, SPEC, SMOKE, b, seed=0, log=logs.append, stop_after=1)  # "killed" after iteration 1
    assert not part["finished"] and not (b / "summary.json").exists()
    train(scenario, SPEC, SMOKE, b, seed=0, log=logs.append)
    assert any("resuming" in m for m in logs)
    wa, wb = weights(a / "checkpoint.pt"), weights(b / "checkpoint.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    # Other settings, or another demand model, never resume from a stale checkpoint.
    logs.clear()
    train(scenario, SPEC, dataclasses.replace(SMOKE, lr=5e-4), b, seed=0, log=logs.append, stop_after=1)
    assert any("other settings" in m for m in logs)
    logs.clear()
    other = dataclasses.replace(scenario, lam=scenario.lam * 1.1)
    train(other, SPEC, dataclasses.replace(SMOKE, lr=5e-4), b, seed=0, log=logs.append, stop_after=1)
    assert any("other settings" in m for m in logs)


class RecordingLive:
    """The two DVCLive calls train() makes, recorded."""

    def __init__(self):
        self.rows, self.current = [], {}

    def log_metric(self, name, value):
        self.current[name] = value

    def next_step(self):
        self.rows.append(self.current)
        self.current = {}


def test_a_checkpoint_without_the_training_log_is_redone_not_resumed(tmp_path, scenario):
    """A resumed run rewrites its log from the checkpoint: one that lacks it must not yield a log of nothing."""
    from sim.agent import load_checkpoint, save_checkpoint

    first = RecordingLive()
    train(scenario, SPEC, SMOKE, tmp_path, seed=0, log=lambda m: None, live=first)
    assert len(first.rows) == SMOKE.iterations
    ckpt = load_checkpoint(tmp_path / "checkpoint.pt")
    state = json.loads(ckpt["state"])
    del state["history"]  # as checkpoints written before the log was kept in them
    save_checkpoint(tmp_path / "checkpoint.pt", {**ckpt, "state": json.dumps(state)})
    logs, again = [], RecordingLive()
    train(scenario, SPEC, SMOKE, tmp_path, seed=0, log=logs.append, live=again)
    assert any("holds no training log: starting afresh" in m for m in logs)
    strip = [{k: v for k, v in r.items() if k not in ("decisions_per_s", "elapsed_s")} for r in again.rows]
    assert strip == [{k: v for k, v in r.items() if k not in ("decisions_per_s", "elapsed_s")} for r in first.rows]
    logs, resumed = [], RecordingLive()  # and a complete checkpoint that holds its log is resumed, log and all
    train(scenario, SPEC, SMOKE, tmp_path, seed=0, log=logs.append, live=resumed)
    assert any("resuming" in m for m in logs) and resumed.rows == again.rows


@pytest.mark.slow
def test_train_stage_resumes_after_sigkill(tmp_path, scenario):
    """Kill ``python -m sim.train`` with SIGKILL after its first checkpoint; the rerun resumes and ends as if uninterrupted."""
    model = write_model_dir(scenario, tmp_path / "model")
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["eval"]["fleets"] = [scenario.fleet]
    params["sim"].update(horizon_s=SPEC.horizon_s, neighbors=SPEC.neighbors, obs_due_intervals=SPEC.obs_due_intervals,
                         dispatch_ratio=SPEC.dispatch_ratio)
    params["ppo"].update(profile="smoke", iterations=40, seeds=1)
    params["ray"]["workers"] = 1
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))

    def cmd(out):
        return [sys.executable, "-m", "sim.train", "--params", str(tmp_path / "params.yaml"), "--model-dir", str(model),
                "--out", str(out), "--live-dir", str(tmp_path / f"live_{out.name}")]

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    ckpt = tmp_path / "killed" / f"fleet_{scenario.fleet}" / "seed_0" / "checkpoint.pt"
    proc = subprocess.Popen(cmd(tmp_path / "killed"), cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert ckpt.exists(), "no checkpoint before the deadline"
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = json.loads(load_checkpoint(ckpt)["state"])["iteration"]
    assert done_before < 40, "training finished before it could be killed"
    rerun = subprocess.run(cmd(tmp_path / "killed"), cwd=REPO, env=env, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert "resuming from" in rerun.stderr
    clean = subprocess.run(cmd(tmp_path / "clean"), cwd=REPO, env=env, capture_output=True, text=True)
    assert clean.returncode == 0, clean.stderr[-2000:]
    wk = weights(tmp_path / "killed" / f"fleet_{scenario.fleet}" / "seed_0" / "checkpoint.pt")
    wc = weights(tmp_path / "clean" / f"fleet_{scenario.fleet}" / "seed_0" / "checkpoint.pt")
    assert all(torch.equal(wk[k], wc[k]) for k in wk)
    # The log of the resumed run is rewritten from the checkpoint's history: every iteration once, in order,
    # with the values of the uninterrupted run (wall-clock figures aside).
    def log(name):
        tsv = tmp_path / name / f"fleet_{scenario.fleet}" / "seed_0" / "plots" / "metrics" / "policy_loss.tsv"
        return [line.split("\t") for line in tsv.read_text().strip().splitlines()[1:]]

    assert [int(step) for step, _ in log("live_killed")] == list(range(40))
    assert log("live_killed") == log("live_clean")


def test_device_auto_is_the_cpu_without_a_gpu_and_cuda_without_one_is_an_error():
    from common.errors import UserError
    from sim.train import resolve_device

    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(UserError, match="ppo.device: cuda, but PyTorch sees no GPU"):
            resolve_device("cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU (the CPU build of torch sees none)")
def test_training_on_cuda_writes_a_policy_that_acts_on_the_cpu(tmp_path, scenario):
    cfg = dataclasses.replace(SMOKE, device="cuda")
    summary = train(scenario, SPEC, cfg, tmp_path, seed=0, log=lambda m: None)
    assert summary["finished"]
    policy = PPO.load(tmp_path / "policy.pt", scenario)
    from sim.arrivals import episode_seed_sequence, sample_episode
    from sim.runner import run_episodes

    arr = [sample_episode(scenario.lam, SPEC.horizon_s, episode_seed_sequence(0, 0))]
    (res,) = run_episodes(scenario, policy, arr, SPEC.horizon_s, SPEC.rebalance_interval, due_intervals=2)
    assert res.arrivals == len(arr[0].time)


def test_the_main_budget_may_be_given_per_fleet_as_written_then_by_vehicles_then_default():
    from sim.schema import PPOParams
    from sim.train import resolve_config

    per_fleet = PPOParams(iterations={"1000": 700, "600": 300})  # as params.yaml writes it: keys quoted
    assert per_fleet.iterations == {1000: 700, 600: 300}
    assert [resolve_config(per_fleet, fleet=m, fleet_spec=m).iterations for m in (1000, 600)] == [700, 300]
    assert resolve_config(per_fleet, fleet=2000, fleet_spec=2000).iterations == 800  # unlisted: the profile's
    assert resolve_config(per_fleet, fleet=2128, fleet_spec="1.25x").iterations == 800
    assert resolve_config(per_fleet).iterations == 800
    mixed = PPOParams(iterations={"1.25x": 50, "600": 30, "default": 9})
    assert resolve_config(mixed, fleet=600, fleet_spec="1.25x").iterations == 50  # the size as written first
    assert resolve_config(mixed, fleet=600, fleet_spec=600).iterations == 30
    assert resolve_config(mixed, fleet=999, fleet_spec=999).iterations == 9
    assert resolve_config(mixed, iterations=4, fleet=600).iterations == 4  # the sweep's budget wins
    assert resolve_config(PPOParams(iterations=5), fleet=600).iterations == 5  # one number: every fleet
    for bad in ({"600": 0}, {"six hundred": 3}, {"600": 2.5}):
        with pytest.raises(ValueError, match="iterations"):
            PPOParams(iterations=bad)


def test_the_default_profile_stops_sooner_at_the_fleets_it_names_and_other_profiles_do_not():
    from sim.schema import PPOParams
    from sim.train import FLEET_ITERATIONS, resolve_config, sweep_iterations

    sizes = {1000: 1000, 600: 600, "1.25x": 2128, 2000: 2000}  # as eval.fleets writes them: vehicles
    main = {spec: resolve_config(PPOParams(), fleet=m, fleet_spec=spec).iterations for spec, m in sizes.items()}
    assert main == {1000: 700, 600: 300, "1.25x": 800, 2000: 800}  # consistency check of FLEET_ITERATIONS
    assert {s: sweep_iterations(PPOParams(), False, m, s) for s, m in sizes.items()} == {1000: 400, 600: 400, "1.25x": 150, 2000: 400}
    assert sweep_iterations(PPOParams(), True, 2128, "1.25x") == 50 and sweep_iterations(PPOParams(), True, 1000, 1000) == 100
    # "1.25x" is looked up as written: a fleet of 2,128 vehicles given as a number gets the profile's 400
    assert sweep_iterations(PPOParams(), False, 2128, 2128) == 400
    for profile, budget in (("paper", 2000), ("smoke", 2)):
        assert profile not in FLEET_ITERATIONS
        assert {resolve_config(PPOParams(profile=profile), fleet=m, fleet_spec=s).iterations for s, m in sizes.items()} == {budget}
    # ppo.iterations overrides the profile's per-fleet budgets: one number everywhere, a mapping where it says
    assert resolve_config(PPOParams(iterations=800), fleet=1000, fleet_spec=1000).iterations == 800
    assert resolve_config(PPOParams(iterations={"600": 400}), fleet=1000, fleet_spec=1000).iterations == 700


def test_a_per_fleet_budget_reaches_each_fleets_training_job(tmp_path, scenario):
    import config
    from sim.train import _job_setup

    model = write_model_dir(scenario, tmp_path / "model")
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["eval"]["fleets"] = [scenario.fleet, 2 * scenario.fleet]
    params["sim"].update(horizon_s=SPEC.horizon_s, neighbors=SPEC.neighbors, dispatch_ratio=SPEC.dispatch_ratio)
    params["ppo"].update(profile="smoke", iterations={str(scenario.fleet): 7})
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    assert config.load(tmp_path / "params.yaml").ppo.iterations == {scenario.fleet: 7}
    job = {"params_file": str(tmp_path / "params.yaml"), "model_dir": str(model), "alpha": 10.0}
    budgets = [_job_setup({**job, "fleet": m, "fleet_spec": m})[1].iterations for m in params["eval"]["fleets"]]
    assert budgets == [7, 2]  # the listed fleet's, and the smoke profile's for the other


def test_the_sweep_budget_is_the_profiles_sweep_iterations_unless_given():
    from sim.schema import PPOParams
    from sim.train import resolve_config, sweep_iterations

    default = PPOParams()
    assert resolve_config(default).iterations == 800  # the main policies' budget
    assert sweep_iterations(default) == 400  # the default profile's sweep budget, half of it
    # ppo.iterations is the main policies' budget only: the sweep's params are ppo.profile and ppo.sweep
    assert sweep_iterations(PPOParams(iterations=100)) == 400
    assert sweep_iterations(PPOParams(sweep={"iterations": 7})) == 7
    assert sweep_iterations(PPOParams(profile="paper")) == 2000  # a profile without a sweep budget: its own
    assert sweep_iterations(PPOParams(profile="smoke")) == 2
    # Fine-tunings of the train stage's policy: the profile's (default 100), else a quarter, at least one.
    assert sweep_iterations(default, warm=True) == 100
    assert sweep_iterations(PPOParams(iterations=100, sweep={"iterations": 7}), warm=True) == 100
    assert sweep_iterations(PPOParams(sweep={"warm_iterations": 9}), warm=True) == 9
    assert sweep_iterations(PPOParams(profile="paper"), warm=True) == 500
    assert sweep_iterations(PPOParams(profile="smoke"), warm=True) == 1
    # Per fleet, as ppo.iterations: the sweep's fleet as written, then its vehicles, then default, then the profile's.
    per_fleet = PPOParams(sweep={"iterations": {"1.25x": 150, "default": 300}, "warm_iterations": {"1.25x": 50}})
    assert sweep_iterations(per_fleet, False, 2128, "1.25x") == 150
    assert sweep_iterations(per_fleet, True, 2128, "1.25x") == 50
    assert sweep_iterations(per_fleet, False, 1000, 1000) == 300
    assert sweep_iterations(per_fleet, True, 1000, 1000) == 100


def test_where_each_sweep_policy_starts():
    from pathlib import Path

    from sim.sweep import alpha_dir, policy_file, start

    assert [start(a, 10.0, "below") for a in (0.01, 1.0, 10.0, 100.0)] == ["warm", "warm", "main", "scratch"]
    assert [start(a, 10.0, "all") for a in (0.01, 10.0, 1000.0)] == ["warm", "main", "warm"]
    assert [start(a, 10.0, "none") for a in (0.01, 10.0, 1000.0)] == ["scratch"] * 3
    assert policy_file(10.0, 10.0, "below", 1000, 2) == Path("models/ppo/fleet_1000/seed_2/policy.pt")
    assert policy_file(10.0, 10.0, "none", 1000, 2) == alpha_dir(10.0) / "fleet_1000" / "seed_2" / "policy.pt"


def test_a_warm_started_run_starts_from_the_given_policy_and_restarts_when_it_changes(tmp_path, scenario):
    from common.errors import UserError

    start = tmp_path / "start"
    train(scenario, SPEC, SMOKE, start, seed=0, log=lambda m: None)
    kept = load_checkpoint(start / "policy.pt")
    # A learning rate so small that one Adam step (about lr per weight) leaves the weights where they began.
    still = dataclasses.replace(SMOKE, iterations=1, lr=1e-12)
    warm, cold = tmp_path / "warm", tmp_path / "cold"
    train(scenario, SPEC, still, warm, seed=0, init=start / "policy.pt", log=lambda m: None)
    train(scenario, SPEC, still, cold, seed=0, log=lambda m: None)
    w_warm, w_cold = weights(warm / "checkpoint.pt"), weights(cold / "checkpoint.pt")
    assert all(torch.allclose(w_warm[k], kept["agent"][k], atol=1e-9) for k in w_warm)
    assert not all(torch.allclose(w_cold[k], kept["agent"][k], atol=1e-3) for k in w_cold)
    # The observation normaliser goes on from the starting policy's statistics.
    rms = load_checkpoint(warm / "checkpoint.pt")["obs_rms"]
    assert rms["count"] == pytest.approx(kept["obs_rms"]["count"] + 10 * still.episodes_per_iteration)
    # The run's settings name the starting policy: retrained differently, the warm run starts afresh.
    settings = json.loads(load_checkpoint(warm / "policy.pt")["settings"])
    assert settings["init"]["iteration"] == kept["iteration"]
    train(scenario, SPEC, dataclasses.replace(SMOKE, lr=5e-4), start, seed=0, log=lambda m: None)
    logs = []
    train(scenario, SPEC, still, warm, seed=0, init=start / "policy.pt", log=logs.append)
    assert any("other settings" in m for m in logs)
    # A run from scratch records no starting policy (its settings and digest are as before warm starts).
    assert "init" not in json.loads(load_checkpoint(cold / "policy.pt")["settings"])
    other = dataclasses.replace(scenario, zone_ids=tuple(z + 1000 for z in scenario.zone_ids))
    with pytest.raises(UserError, match="policy.pt: trained on zones"):
        train(other, SPEC, still, tmp_path / "x", seed=0, init=start / "policy.pt", log=lambda m: None)
    with pytest.raises(UserError, match="no trained PPO policy to warm-start from"):
        train(scenario, SPEC, still, tmp_path / "y", seed=0, init=tmp_path / "none.pt", log=lambda m: None)
