"""PPO's algorithm (sim/ppo): advantage estimates by hand, a small-budget training run, exact resume, warm starts,
resume after a kill."""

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

from sim.policies import Policy
from sim.policies.maxweight import MaxWeight
from sim.policies.ppo import PPO
from sim.policies.registry import make_policy
from sim.ppo import algorithm
from sim.ppo.agent import RunningMeanStd
from sim.ppo.algorithm import gae
from sim.ppo.checkpoint import load as load_checkpoint
from sim.ppo.settings import EnvSpec, config_for
from sim.scenario import write_model_dir
from sim.schema import TrainView
from tests import params as P
from tests.helpers import REPO
from tests.scenarios import random_scenario

SPEC = EnvSpec(alpha=10.0, neighbors=2, dispatch_ratio=0.5, rebalance_interval=100, horizon_s=1000,
               obs_due_intervals=2, evmt_unit="miles", queue_weights="none")
SMOKE = dataclasses.replace(config_for(P.view(TrainView, {"ppo.profile": "smoke"}).ppo, 40, device="cpu"), iterations=3)
#: The sim params of SPEC's encoding: an evaluation of its policies must run with them (sim.policies.ppo).
ENCODING = {"neighbors": SPEC.neighbors, "dispatch_ratio": SPEC.dispatch_ratio,
            "obs_due_intervals": SPEC.obs_due_intervals, "rebalance_interval": SPEC.rebalance_interval}


def train(scenario, spec, config, out, seed, **kw):
    """A run with MaxWeight (k = spec.neighbors) as its validation's baseline, as the train stage builds it."""
    baseline = MaxWeight(scenario, P.policy_config(neighbors=spec.neighbors))
    return algorithm.train(scenario, spec, config, out, seed, baseline_policy=baseline, **kw)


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


def _scaled(rew, memory):
    rms = RunningMeanStd(())
    rms.count = np.asarray(1.0)  # a round start, so that the known answers below are exact
    out = algorithm.scale_rewards(np.asarray(rew, np.float32), 0.0, rms, memory)
    return out[:, 0], rms


def test_reward_scale_known_answer_with_and_without_a_memory():
    # One episode, gamma 0: each step's return is its reward, 2; the statistics start at mean 0, var 1, count 1.
    # Step 0: count 1 + 1 = 2, mean 2/2 = 1, var (1 * 1 + 0 + 2**2 * 1 * 1 / 2) / 2 = 1.5.
    # Step 1, no memory: count 3, mean 1 + 1/3, var (1.5 * 2 + 0 + 1 * 2 * 1 / 3) / 3 = 11/9.
    # Step 1, memory 1 (the count held at 1 after step 0): count 2, mean 1.5, var (1.5 + 0 + 1 / 2) / 2 = 1.
    out, rms = _scaled([[2.0], [2.0]], np.inf)
    assert out == pytest.approx([2 / np.sqrt(1.5), 2 / np.sqrt(11 / 9)], rel=1e-6)
    assert (float(rms.mean), float(rms.var), float(rms.count)) == pytest.approx((4 / 3, 11 / 9, 3.0))
    out, rms = _scaled([[2.0], [2.0]], 1.0)
    assert out == pytest.approx([2 / np.sqrt(1.5), 2 / np.sqrt(1.0)], rel=1e-6)
    assert (float(rms.mean), float(rms.var), float(rms.count)) == pytest.approx((1.5, 1.0, 1.0))


def test_a_reward_memory_lets_the_scale_follow_a_shrinking_return():
    # Rewards a hundred times smaller after 50 steps, as a learning policy's costs fall: without a memory the
    # scale stays near the first returns' deviation; with one it comes down to the new returns'.
    rng = np.random.default_rng(0)
    rew = np.concatenate([rng.normal(0, 100, (50, 8)), rng.normal(0, 1, (2000, 8))]).astype(np.float32)
    recent = [np.abs(algorithm.scale_rewards(rew, 0.0, RunningMeanStd(()), m)[-100:]).mean() for m in (np.inf, 8 * 50)]
    assert recent[0] < 0.1 < 0.5 < recent[1]


def test_a_run_records_its_reward_memory_only_when_set(scenario):
    # Runs without a memory keep the settings, and so the digests, of the runs written before it existed.
    from sim.ppo.checkpoint import run_settings

    without, d0 = run_settings(scenario, SPEC, dataclasses.replace(SMOKE, reward_memory=None), 0)
    with_, d10 = run_settings(scenario, SPEC, dataclasses.replace(SMOKE, reward_memory=10), 0)
    assert "reward_memory" not in without["config"] and with_["config"]["reward_memory"] == 10
    assert d0 != d10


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
    policy = make_policy("PPO", scenario, P.policy_config(models_dir=str(tmp_path / "models"), seed=0, **ENCODING))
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
    """What train() asks of DVCLive (sim.ppo.algorithm._log_row: the metrics, then the step's summary), recorded."""

    def __init__(self):
        self.rows, self.current, self.step = [], {}, 0

    def log_metric(self, name, value):
        self.current[name] = value

    def make_summary(self):
        self.rows.append(self.current)
        self.current = {}


def test_a_resumed_run_rewrites_its_whole_log_from_the_checkpoint(tmp_path, scenario):
    first = RecordingLive()
    train(scenario, SPEC, SMOKE, tmp_path, seed=0, log=lambda m: None, live=first)
    assert len(first.rows) == SMOKE.iterations
    logs, resumed = [], RecordingLive()  # a finished run rerun: its checkpoint holds the log, which is logged again
    train(scenario, SPEC, SMOKE, tmp_path, seed=0, log=logs.append, live=resumed)
    assert any("resuming" in m for m in logs) and resumed.rows == first.rows


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_train_stage_resumes_after_a_kill_and_keeps_the_previous_run_until_it_finishes(tmp_path, scenario, sig):
    """A finished run of other settings is in place; ``python -m sim.train`` with new settings is killed
    after its first checkpoint. The previous run's files are untouched, the rerun resumes from the new
    run's own checkpoint, and the folder then holds the new run, as if uninterrupted. SIGTERM used to end the
    stage as abruptly as SIGKILL (no message, its temporaries left; under Ray an abort with a C stack dump):
    now it ends at once with one line and exit status 143, its temporaries removed."""
    import hashlib

    model = write_model_dir(scenario, tmp_path / "model")

    def params(iterations):
        P.write(tmp_path, {"eval.fleets": [scenario.fleet], "sim.horizon_s": SPEC.horizon_s,
                           "sim.neighbors": SPEC.neighbors, "sim.obs_due_intervals": SPEC.obs_due_intervals,
                           "sim.dispatch_ratio": SPEC.dispatch_ratio, "ppo.profile": "smoke",
                           "ppo.profiles.smoke.iterations": iterations, "ppo.profiles.smoke.seeds": 1, "ray.workers": 1})

    def cmd(out):
        return [sys.executable, "-m", "sim.train", "--params", str(tmp_path / "params.yaml"), "--model-dir", str(model),
                "--out", str(out), "--live-dir", str(tmp_path / f"live_{out.name}")]

    def digests(*folders):
        return {str(p.relative_to(tmp_path)): hashlib.sha256(p.read_bytes()).hexdigest()
                for f in folders for p in sorted(f.rglob("*")) if p.is_file()}

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # Enough iterations that the kill, 0.3 s after the new run's first checkpoint, lands before its end: a smoke
    # iteration takes milliseconds, and 40 of them have finished within that time.
    iterations = 300
    run = tmp_path / "killed" / f"fleet_{scenario.fleet}" / "seed_0"
    work = tmp_path / ".training" / "killed" / f"fleet_{scenario.fleet}"  # the work area, outside the outputs
    log_dir = tmp_path / "live_killed" / f"fleet_{scenario.fleet}" / "seed_0"
    params(4)
    previous = subprocess.run(cmd(tmp_path / "killed"), cwd=REPO, env=env, capture_output=True, text=True)
    assert previous.returncode == 0, previous.stderr[-2000:]
    before = digests(tmp_path / "killed", tmp_path / "live_killed")  # the whole output trees
    assert json.loads((run / "summary.json").read_text())["state"]["iteration"] == 4

    params(iterations)
    proc = subprocess.Popen(cmd(tmp_path / "killed"), cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    found = []
    while not found and time.time() < deadline and proc.poll() is None:
        found = list(work.glob("seed_0.run-*/checkpoint.pt"))
        time.sleep(0.05)
    assert found, "no checkpoint of the new run before the deadline"
    time.sleep(0.3)
    proc.send_signal(sig)
    t0 = time.monotonic()
    _, stderr = proc.communicate(timeout=30)
    if sig == signal.SIGTERM:
        assert time.monotonic() - t0 < 30 and proc.returncode == 143, (proc.returncode, stderr[-2000:])
        assert "Traceback" not in stderr, stderr[-2000:]
        errors = [line for line in stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and "sim.train: stopped by SIGTERM" in errors[0], stderr[-2000:]
        assert not list(work.glob(".*.tmp*")), "the stopped run's temporaries were left behind"
    done_before = json.loads(load_checkpoint(found[0])["state"])["iteration"]
    assert done_before < iterations, "training finished before it could be killed"
    assert digests(tmp_path / "killed", tmp_path / "live_killed") == before, \
        "the killed run changed the previous run's outputs, or left files among them"

    rerun = subprocess.run(cmd(tmp_path / "killed"), cwd=REPO, env=env, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert "resuming from" in rerun.stderr
    assert not list(work.glob("seed_0.run-*")), "the finished run's work folder was left behind"
    assert not list(work.glob(".*.tmp*")), "the finished run's temporaries were left behind"
    assert json.loads((run / "summary.json").read_text())["state"]["iteration"] == iterations
    clean = subprocess.run(cmd(tmp_path / "clean"), cwd=REPO, env=env, capture_output=True, text=True)
    assert clean.returncode == 0, clean.stderr[-2000:]
    wk = weights(run / "checkpoint.pt")
    wc = weights(tmp_path / "clean" / f"fleet_{scenario.fleet}" / "seed_0" / "checkpoint.pt")
    assert all(torch.equal(wk[k], wc[k]) for k in wk)
    # The log of the resumed run is rewritten from the checkpoint's history: every iteration once, in order,
    # with the values of the uninterrupted run (wall-clock figures aside).
    def log(name):
        tsv = tmp_path / name / f"fleet_{scenario.fleet}" / "seed_0" / "plots" / "metrics" / "policy_loss.tsv"
        return [line.split("\t") for line in tsv.read_text().strip().splitlines()[1:]]

    assert [int(step) for step, _ in log("live_killed")] == list(range(iterations))
    assert log("live_killed") == log("live_clean")


def test_evaluation_refuses_a_policy_trained_at_another_fleet_or_on_another_model(tmp_path, scenario):
    import shutil

    from common.errors import UserError

    trained = tmp_path / "ppo" / f"fleet_{scenario.fleet}" / "seed_0"
    train(scenario, SPEC, SMOKE, trained, seed=0, log=lambda m: None)
    def config(alpha=SPEC.alpha, **changes):
        return dataclasses.replace(P.policy_config(models_dir=tmp_path, seed=0, **{**ENCODING, **changes}),
                                   alpha=alpha)

    PPO(scenario, config())  # its own fleet, model, encoding and alpha: loads
    other = scenario.with_fleet(scenario.fleet + 10)
    shutil.copytree(trained, tmp_path / "ppo" / f"fleet_{other.fleet}" / "seed_0")
    with pytest.raises(UserError, match=f"trained at fleet {scenario.fleet}, not {other.fleet}"):
        PPO(other, config())
    changed = dataclasses.replace(scenario, lam=scenario.lam * 1.5)
    with pytest.raises(UserError, match="trained on another demand model"):
        PPO(changed, config())
    with pytest.raises(UserError, match=r"trained with alpha 10\.0 \(this run: 100\.0\)"):
        PPO(scenario, config(alpha=100.0))
    with pytest.raises(UserError, match=r"trained with dispatch_ratio 0\.5 \(this run: 1\.0\), obs_due_intervals 2 "
                                        r"\(this run: 3\) \(retrain it"):
        PPO(scenario, config(dispatch_ratio=1.0, obs_due_intervals=3))


def test_device_auto_is_the_cpu_without_a_gpu_and_cuda_without_one_is_an_error():
    from common.errors import UserError
    from sim.ppo.settings import resolve_device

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
    # from scratch: the initial weights, at least one Adam step (about lr = 1e-3 per weight) from the kept ones
    assert max(float((w_cold[k] - kept["agent"][k]).abs().max()) for k in w_cold) > 1e-4
    # The observation normaliser goes on from the starting policy's statistics.
    # (pooled over the zones with the shared network: n values of a group per observation)
    rms = load_checkpoint(warm / "checkpoint.pt")["obs_rms"]
    per_obs = scenario.n if still.architecture == "shared" else 1
    block = slice(0, scenario.n)  # every position of the first block (waiting passengers)
    added = 10 * still.episodes_per_iteration * per_obs
    assert rms["count"][block].numpy() == pytest.approx(kept["obs_rms"]["count"][block].numpy() + added)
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
