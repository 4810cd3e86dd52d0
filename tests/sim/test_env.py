"""Gymnasium env and batched vector env: API conformance, observation, action, reward, truncation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sim.env import ENV_ID, RebalanceEnv, RebalanceVectorEnv
from sim.scenario import write_model_dir
from tests.scenarios import paper_like_scenario, random_scenario

SMALL = dict(fleet=30, neighbors=2, horizon_s=2000, rebalance_interval=100)


@pytest.fixture(scope="module")
def scenario():
    return random_scenario(21, n=4, fleet=30, max_tt=250, rate=0.3)


@pytest.mark.filterwarnings("ignore:.*Box observation space maximum value is infinity")
def test_check_env_passes(scenario):
    env = RebalanceEnv(scenario=scenario, **SMALL)
    check_env(env, skip_render_check=True)


def test_registered_env_runs_on_a_model_directory(tmp_path):
    model = write_model_dir(paper_like_scenario(), tmp_path / "model")
    env = gym.make(ENV_ID, model_dir=str(model))
    obs, info = env.reset(seed=0)
    assert obs.shape == (20 * 6,) and obs.dtype == np.float32
    assert env.action_space == gym.spaces.MultiDiscrete([20] * 20)  # keep, or any of the 19 others (k = all)
    assert env.unwrapped.alpha == 10.0
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert not term and not trunc and info["t"] == 100 and np.isfinite(r)
    assert gym.make(ENV_ID, model_dir=str(model), alpha=3.0).unwrapped.alpha == 3.0


def test_env_has_no_built_in_demand(scenario, tmp_path):
    with pytest.raises(ValueError, match="exactly one of scenario= or model_dir="):
        gym.make(ENV_ID)
    with pytest.raises(ValueError, match="exactly one"):
        RebalanceEnv(scenario=scenario, model_dir=str(tmp_path))


def test_observation_layout_and_normalisation(scenario):
    env = RebalanceEnv(scenario=scenario, obs_due_intervals=2, **SMALL)
    env.reset(seed=1)
    for _ in range(3):
        obs, *_ = env.step(np.ones(4, np.int64))
    s = env.sim
    scale = 30 / 4
    due = s.due(2)[0]
    blocks = obs.reshape(5, 4) * scale
    np.testing.assert_allclose(blocks[0], s.p[0], rtol=1e-6)
    np.testing.assert_allclose(blocks[1], s.v[0], rtol=1e-6)
    np.testing.assert_allclose(blocks[2:4], due, rtol=1e-6)
    np.testing.assert_allclose(blocks[4], s.in_transit[0] - due.sum(axis=0), rtol=1e-6)
    np.testing.assert_allclose(blocks[1:].sum(), 30, rtol=1e-5)  # the whole fleet, idle or on its way


def test_actions_to_y(scenario):
    env = RebalanceEnv(scenario=scenario, dispatch_ratio=0.5, **SMALL)
    nbr = env.enc.nbr
    y = env.enc.actions_to_y(np.array([[1, 0, 2, 1]]), np.array([[5, 3, 0, 1]]))[0]
    expected = np.zeros((4, 4), np.int64)
    expected[0, nbr[0, 0]] = 2  # floor(0.5 * 5); node 1 keeps its vehicles; node 2 has none
    np.testing.assert_array_equal(y, expected)  # node 3: floor(0.5 * 1) = 0
    env2 = RebalanceEnv(scenario=scenario, dispatch_ratio=0.29, **SMALL)
    assert env2.enc.actions_to_y(np.array([[1, 0, 0, 0]]), np.array([[100, 0, 0, 0]])).sum() == 29


def test_reward_is_the_papers_and_sums_to_wait_and_evmt(scenario):
    rng = np.random.default_rng(0)
    actions = [rng.integers(0, 3, 4) for _ in range(20)]
    runs = {}
    for alpha in (0.0, 10.0):
        env = RebalanceEnv(scenario=scenario, alpha=alpha, reward_scale=0.01, evmt_unit="miles", queue_weights="none",
                           **SMALL)  # the paper's equation read in miles; tests/test_objective.py has the other
        env.reset(seed=5)
        rewards, infos = [], []
        for k, a in enumerate(actions):
            _, r, term, trunc, info = env.step(a)
            rewards.append(r)
            infos.append(info)
            assert not term and trunc == (k == 19)
        runs[alpha] = (np.array(rewards), infos)
    r0, infos = runs[0.0]
    r10, infos10 = runs[10.0]
    evmt = np.array([i["evmt"] for i in infos])
    queue = np.array([i["queue"] for i in infos])
    assert evmt.sum() > 0
    np.testing.assert_allclose(r0, -0.01 * queue)
    np.testing.assert_allclose(r10, 0.01 * (-queue - 10.0 * evmt))
    res = infos10[-1]["episode_result"]
    # Over the episode: sum of rewards = -(total wait seconds) / Delta - alpha * EVMT
    assert sum(i["reward_raw"] for i in infos10) == pytest.approx(
        -res["total_wait_min"] * 60 / 100 - 10.0 * res["evmt_miles"])
    assert res["evmt_miles"] == pytest.approx(evmt.sum())


def test_truncation_after_horizon_over_interval_decisions(scenario):
    env = RebalanceEnv(scenario=scenario, **SMALL)
    env.reset(seed=0)
    steps = 0
    while True:
        *_, term, trunc, _ = env.step(env.action_space.sample())
        steps += 1
        assert not term
        if trunc:
            break
    assert steps == 20
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())


def test_paper_length_episode_has_360_decisions():
    env = RebalanceEnv(scenario=paper_like_scenario(), fleet=1000)
    env.reset(seed=0)
    steps, trunc = 0, False
    zero = np.zeros(20, np.int64)
    while not trunc:
        *_, trunc, _ = env.step(zero)
        steps += 1
    assert steps == 360


# ------------------------------------------------------------------ vector env
def test_vector_env_shapes_autoreset_and_final_obs(scenario):
    venv = RebalanceVectorEnv(4, scenario=scenario, **SMALL)
    obs, _ = venv.reset(seed=3)
    assert obs.shape == (4, 24) and venv.single_observation_space.shape == (24,)
    assert venv.action_space.shape == (4, 4) and venv.metadata["autoreset_mode"].value == "SameStep"
    first = obs.copy()
    rng = np.random.default_rng(1)
    for k in range(20):
        obs, rew, term, trunc, info = venv.step(rng.integers(0, 3, (4, 4)))
        assert obs.shape == (4, 24) and obs.dtype == np.float32 and rew.shape == (4,) and rew.dtype == np.float32
        assert not term.any()
        if k < 19:
            assert not trunc.any() and "final_obs" not in info
    assert trunc.all() and info["_final_obs"].all() and info["_episode"].all()
    assert info["final_obs"].shape == (4, 24)
    assert not np.array_equal(info["final_obs"], obs)
    ep = info["episode"]
    assert (ep["l"] == 20).all() and (ep["arrivals"] > 0).all()
    # the default reward is the authors' reading: arrival-share-weighted queues, EVMT per max row sum of d
    obj = venv.enc.objective
    assert obj.weighted and obj.evmt_unit_miles == pytest.approx(scenario.dist.sum(axis=1).max())
    np.testing.assert_allclose(ep["r"], -ep["weighted_wait_s"] / 100 - 10.0 * ep["evmt_miles"] / obj.evmt_unit_miles)
    # the new episodes start at t = 0 with the initial fleet and fresh passengers
    assert (venv.sim.t == 0).all()
    np.testing.assert_array_equal(first[:, 4:8] * 30 / 4 <= venv.sim.scenario.initial_vehicles(), True)
    assert not np.array_equal(venv.sim.st.n_pass, ep["arrivals"])
    obs2, *_ = venv.step(np.zeros((4, 4), np.int64))
    assert obs2.shape == (4, 24)


def test_vector_env_matches_single_envs_and_is_reproducible(scenario):
    venv = RebalanceVectorEnv(3, scenario=scenario, alpha=2.0, **SMALL)
    obs, _ = venv.reset(seed=11)
    slots = np.random.SeedSequence(11).spawn(3)
    singles = []
    for b in range(3):
        env = RebalanceEnv(scenario=scenario, alpha=2.0, **SMALL)
        o, _ = env.reset(options={"seed_sequence": slots[b].spawn(1)[0]})
        np.testing.assert_array_equal(o, obs[b])
        singles.append(env)
    rng = np.random.default_rng(0)
    for _ in range(6):
        a = rng.integers(0, 3, (3, 4))
        obs, rew, *_ = venv.step(a)
        for b, env in enumerate(singles):
            o, r, *_ = env.step(a[b])
            np.testing.assert_array_equal(o, obs[b])
            assert r == pytest.approx(float(rew[b]), rel=1e-6)
    again = RebalanceVectorEnv(3, scenario=scenario, alpha=2.0, **SMALL)
    np.testing.assert_array_equal(again.reset(seed=11)[0], venv.reset(seed=11)[0])
    assert len({env.sim.result(0).arrivals for env in singles}) > 1  # distinct passengers per slot


def test_observation_from_a_decision_batch_equals_the_envs(scenario):
    """What a PPO policy computes inside sim.evaluate is what it was trained on."""
    from sim.runner import decision_batch

    env = RebalanceEnv(scenario=scenario, **SMALL)
    obs, _ = env.reset(seed=2)
    for _ in range(4):
        obs, *_ = env.step(np.full(4, 2, np.int64))
    db = decision_batch(env.sim, 5)  # looks further ahead than the observation needs
    np.testing.assert_array_equal(env.enc.observe_arrays(db.p, db.v, db.due, db.in_transit)[0], obs)
