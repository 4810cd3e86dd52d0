"""The compiled actor and rollout (sim/ppo/actor.py, sim/ppo/rollout.py) against the torch networks and the env:
the same logits and values, draws that follow the softmax, the env's observations, the same episodes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sim.arrivals import episode_seed_sequence, sample_episode
from sim.env import Encoding, RebalanceVectorEnv
from sim.ppo import actor
from sim.ppo.agent import RunningMeanStd, make_agent, obs_groups
from sim.ppo.rollout import Player, _update_rms
from sim.policies.ppo import PPO
from sim.runner import run_python
from sim.core import BatchSim
from tests.scenarios import random_scenario, with_bins

ARCHS = ("mlp", "shared")


def encoding(sc, **kw) -> Encoding:
    args = dict(alpha=10.0, neighbors=3, dispatch_ratio=0.5, obs_due_intervals=2, rebalance_interval=100,
                evmt_unit="miles", queue_weights="none", horizon_s=2000)
    args.update(kw)
    return Encoding(sc, args.pop("alpha"), args.pop("neighbors"), args.pop("dispatch_ratio"),
                    args.pop("obs_due_intervals"), args.pop("rebalance_interval"), args.pop("evmt_unit"),
                    args.pop("queue_weights"), horizon_s=args.pop("horizon_s"))


@pytest.fixture(scope="module")
def sc():
    return random_scenario(4, n=6, fleet=40, max_tt=300, rate=0.2)


def agent_for(arch, enc, seed=0):
    torch.manual_seed(seed)
    ag = make_agent(arch, enc, hidden=16, layers=2, zone_hidden=8, zone_embed=4)
    with torch.no_grad():  # away from the near-uniform start, so that the logits differ and matter
        for p in ag.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return ag


@pytest.mark.parametrize("arch", ARCHS)
def test_the_compiled_forward_pass_is_the_torch_networks(sc, arch):
    enc = encoding(sc)
    ag = agent_for(arch, enc)
    o = np.random.default_rng(1).standard_normal((5, enc.obs_dim)).astype(np.float32)
    params, layout = actor.pack(ag)
    nbr, dnorm, static = actor.context(ag, enc.n, enc.nbr.shape[1])
    lg = np.zeros((5, enc.n, enc.nbr.shape[1] + 1), np.float32)
    value = np.full(5, np.nan, np.float32)
    actor.forward(o, params, layout, nbr, dnorm, static, lg, value)
    with torch.no_grad():
        t_lg, t_v = ag.heads(ag.prepare(torch.from_numpy(o)))
    np.testing.assert_allclose(lg, t_lg.numpy(), rtol=1e-4, atol=1e-5)
    if actor.has_value(layout):
        np.testing.assert_allclose(value, t_v.numpy(), rtol=1e-4, atol=1e-4)
    else:
        assert np.isnan(value).all()  # the mlp's value is a network of its own: the learner runs it


def test_draws_follow_the_softmax_and_greedy_is_the_argmax():
    lg = np.array([[[2.0, 0.0, -1.0], [0.0, 0.0, 0.0]]], np.float32)  # (B=1, n=2, C=3)
    rng = np.random.default_rng(0)
    counts = np.zeros((2, 3))
    act, logp = np.zeros((1, 2), np.int64), np.zeros(1)
    for _ in range(20_000):
        actor.choose(lg, rng.random((1, 2)), False, act, logp)
        counts[0, act[0, 0]] += 1
        counts[1, act[0, 1]] += 1
        expected = np.log(np.exp(lg[0, 0]) / np.exp(lg[0, 0]).sum())[act[0, 0]] + np.log(1 / 3)
        assert logp[0] == pytest.approx(expected, rel=1e-6)
    p = np.exp(lg[0]) / np.exp(lg[0]).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(counts / counts.sum(axis=1, keepdims=True), p, atol=0.01)
    actor.choose(lg, np.zeros((1, 2)), True, act, logp)
    assert act.tolist() == [[0, 0]]  # the first of equal logits


@pytest.mark.parametrize("arch", ARCHS)
def test_the_learners_log_probabilities_are_the_actors(sc, arch):
    # The update's first probability ratio is the learner's log-probability over the actor's: 1 before any step.
    enc = encoding(sc)
    ag = agent_for(arch, enc, seed=3)
    o = np.random.default_rng(2).standard_normal((6, enc.obs_dim)).astype(np.float32)
    params, layout = actor.pack(ag)
    nbr, dnorm, static = actor.context(ag, enc.n, enc.nbr.shape[1])
    lg = np.zeros((6, enc.n, enc.nbr.shape[1] + 1), np.float32)
    actor.forward(o, params, layout, nbr, dnorm, static, lg, np.zeros(6, np.float32))
    act, logp = np.zeros((6, enc.n), np.int64), np.zeros(6)
    actor.choose(lg, np.random.default_rng(3).random((6, enc.n)), False, act, logp)
    with torch.no_grad():
        t_logp, entropy, _ = ag.evaluate(ag.prepare(torch.from_numpy(o)), torch.from_numpy(act))
    np.testing.assert_allclose(t_logp.numpy(), logp, rtol=1e-4, atol=1e-4)
    assert (entropy.numpy() > 0).all() and (entropy.numpy() <= enc.n * np.log(lg.shape[2]) + 1e-4).all()


def test_pooled_normalisation_is_numpys_over_each_group():
    rng = np.random.default_rng(2)
    groups = np.array([0, 0, 0, 1, 1, 2])
    rms = RunningMeanStd((6,), groups)
    mean, var, count = rms.mean.copy(), rms.var.copy(), np.full(6, 1e-4)
    chunks = [rng.normal(3.0, 2.0, size=(8, 6)) for _ in range(5)]
    for x in chunks:
        rms.update(x)
        _update_rms(x, mean, var, count, groups, 3)
    np.testing.assert_allclose(mean, rms.mean, rtol=1e-12)
    np.testing.assert_allclose(var, rms.var, rtol=1e-12)
    allx = np.concatenate(chunks)
    for g in range(3):
        vals = allx[:, groups == g]
        assert rms.mean[groups == g] == pytest.approx(vals.mean(), rel=1e-5)  # the prior count 1e-4 aside
        assert rms.var[groups == g] == pytest.approx(vals.var(), rel=1e-4)


@pytest.mark.parametrize("arch", ARCHS)
def test_the_compiled_rollout_sees_the_envs_observations_and_plays_its_episodes(sc, arch):
    """Greedy play in compiled code gives the episodes of the same policy asked decision by decision."""
    enc = encoding(sc)
    ag = agent_for(arch, enc)
    rms = RunningMeanStd((enc.obs_dim,), obs_groups(arch, enc))
    arrivals = [sample_episode(sc, 2000, episode_seed_sequence(3, e)) for e in range(3)]
    player = Player(enc, 3)
    # the normaliser learns from the first play, then both paths use the same one
    player.play(arrivals, ag, rms, np.random.default_rng(0).random((20, 3, enc.n)), learn=True)
    fast = player.play(arrivals, ag, rms, None, learn=False, greedy=True)
    fast_results = [player.sim.result(b) for b in range(3)]
    slow = BatchSim(sc, 3, 2000, 100)
    slow.reset(arrivals)
    run_python(slow, PPO.from_agent(ag, rms, enc), due_intervals=2)
    for a, b in zip(fast_results, [slow.result(b) for b in range(3)]):
        assert a.scalars() == b.scalars()
    # the first decision's observation is the env's, normalised
    env = RebalanceVectorEnv(3, scenario=sc, fleet=40, alpha=10.0, neighbors=3, dispatch_ratio=0.5, horizon_s=2000,
                             obs_due_intervals=2, evmt_unit="miles", queue_weights="none", patience_s=None,
                             abandon_weight=0.0, rebalance_interval=100)
    env.sim.reset(arrivals)
    obs0 = env.enc.observe(env.sim)
    expected = np.clip((obs0 - rms.mean) / np.sqrt(rms.var + 1e-8), -10, 10).astype(np.float32)
    np.testing.assert_allclose(fast.obs[0], expected, rtol=1e-6, atol=1e-6)


def test_the_time_of_day_reaches_the_compiled_observation():
    base = random_scenario(21, n=4, fleet=30, max_tt=250, rate=0.3)
    H = 3600
    sc = with_bins(base, ((17 * H, 17 * H + 600), (17 * H + 600, 17 * H + 1200)), np.stack([base.lam, base.lam * 2]))
    enc = encoding(sc, horizon_s=1200, neighbors=2)
    ag = agent_for("shared", enc)
    arrivals = [sample_episode(sc, 1200, episode_seed_sequence(0, e)) for e in range(2)]
    played = Player(enc, 2).play(arrivals, ag, None, None, learn=False, greedy=True)
    t = np.arange(12) * 100
    expected = enc.time_block(t)  # (T, 3): sin, cos of the clock time, t / T
    np.testing.assert_allclose(played.obs[:, 0, -3:], expected, rtol=1e-6, atol=1e-6)
