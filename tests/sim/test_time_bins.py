"""Time bins in the simulator: piecewise-constant rates drawn exactly, the horizon within the bins, the
time of day in the observation, PPO over a multi-bin model, the peak bin's fluid bound, waits per bin.

With one bin every draw is today's, bit for bit (pinned digests of the draws made before bins existed).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env
from scipy import stats

from common.errors import UserError
from sim.arrivals import Arrivals, episode_seed_sequence, paper_episode, sample_episode
from sim.env import RebalanceEnv, RebalanceVectorEnv
from sim.scenario import Scenario, write_model_dir
from tests.helpers import REPO, stage_error
from tests.scenarios import line_scenario, random_scenario, with_bins
from tests import params as P

H = 3600
# Three bins of unequal lengths from 06:00, each with its own origin-destination pattern; the third
# has no demand at all.
BINS3 = ((6 * H, 6 * H + 2000), (6 * H + 2000, 6 * H + 5000), (6 * H + 5000, 6 * H + 6500))


def _three_bins(n: int = 3) -> Scenario:
    base = random_scenario(11, n=n, rate=0.6)
    other = random_scenario(12, n=n, rate=0.9).lam
    return with_bins(base, BINS3, np.stack([base.lam, other, np.zeros((n, n))]))


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


# ------------------------------------------------------------------ the draws
def test_counts_per_bin_and_pair_match_the_rates():
    """Over E episodes the count of pair (i, j) in bin b is Poisson(lambda_ij(b) W_b E); per-second counts
    of bin b are Poisson(Lambda_b). Tolerances from the Poisson law, Bonferroni over every test."""
    sc = _three_bins()
    E, T = 40, sc.span_s
    widths = np.diff([a for a, _ in BINS3] + [BINS3[-1][1]])
    counts = np.zeros((3, 3, 3))  # bin, origin, destination
    per_second = np.zeros((E, T))
    for e in range(E):
        a = sample_episode(sc, T, episode_seed_sequence(5, e))
        np.add.at(counts, (sc.bin_of_step(a.time), a.origin, a.dest), 1)
        np.add.at(per_second[e], a.time, 1)
    expected = sc.bin_lam * (widths * E)[:, None, None]
    assert (counts[expected == 0] == 0).all()  # no pair of zero rate, no passenger in the empty bin
    tested = expected > 0
    # Every test two-sided at a family-wise false-alarm probability of 1e-4 (Bonferroni): the cells, and
    # the dispersion of the per-second counts in each of the two bins with demand.
    z_max = stats.norm.isf(1e-4 / (2 * (tested.sum() + 2)))
    z = (counts[tested] - expected[tested]) / np.sqrt(expected[tested])  # Poisson: variance = mean
    assert np.abs(z).max() < z_max
    edges = np.cumsum(np.r_[0, widths])
    for b in range(2):
        # D = sum (x - L)^2 / L over the N = W_b E seconds of bin b, x ~ Poisson(L = Lambda_b): E D = N and,
        # from the Poisson's fourth central moment L + 3 L^2, Var D = N (2 + 1 / L).
        x = per_second[:, edges[b]:edges[b + 1]].ravel()
        lam_b = sc.bin_lam[b].sum()
        d = ((x - lam_b) ** 2 / lam_b).sum()
        assert abs(d - x.size) / np.sqrt(x.size * (2 + 1 / lam_b)) < z_max
        assert abs(x.mean() - lam_b) / np.sqrt(lam_b / x.size) < z_max
    assert sc.expected_arrivals(T) == pytest.approx((sc.bin_lam.sum(axis=(1, 2)) * widths).sum())


def test_one_bin_draws_are_todays_bit_for_bit():
    """bins=() and one stated bin draw what an (n, n) rate always drew (digest pinned before bins existed)."""
    lam = random_scenario(3).lam
    plain = random_scenario(3)
    stated = with_bins(plain, ((8 * H, 9 * H),), lam[None])
    model = stated.to_model()
    assert stated.n_bins == 1 and stated.span_s is None and model.bins == ((8 * H, 9 * H),)
    ss = lambda: episode_seed_sequence(7, 2)  # noqa: E731
    draws = [sample_episode(d, 5000, ss(), 300.0) for d in (lam, plain, stated, plain.to_model(), model)]
    for a in draws:
        assert _digest(a.time, a.origin, a.dest, a.patience) == \
            "aa72f5a54817442014880583023907f150dc79dc1b9b159ec044ee20b94258cc"
    for d in (lam, stated, model):  # the paper's own episode too
        p = paper_episode(d, 3000)
        assert _digest(p.time, p.origin, p.dest) == "11323567b94bd82caef7570ad970c5325492354c70e0bdec3832c43e2c0e6fae"


def test_a_horizon_shorter_than_the_span_draws_the_bins_it_reaches():
    sc = _three_bins()
    full = sample_episode(sc, sc.span_s, episode_seed_sequence(0, 0))
    short = sample_episode(sc, 1500, episode_seed_sequence(0, 0))
    assert short.count and short.time.max() < 1500
    # the per-second uniforms come first, so the seconds both episodes share have the same counts
    np.testing.assert_array_equal(np.bincount(short.time, minlength=1500),
                                  np.bincount(full.time, minlength=sc.span_s)[:1500])
    p = paper_episode(sc, sc.span_s)
    assert p.count and (sc.bin_of_step(p.time) < 2).all()  # the authors' draws per bin: none in the empty bin


def test_a_horizon_beyond_the_span_is_a_one_line_error(tmp_path, capsys):
    sc = _three_bins()
    for call in (lambda: sample_episode(sc, 6501, episode_seed_sequence(0, 0)),
                 lambda: paper_episode(sc, 6501),
                 lambda: RebalanceEnv(scenario=sc, fleet=10, neighbors=1, horizon_s=6600),
                 lambda: RebalanceVectorEnv(2, scenario=sc, fleet=10, neighbors=1, horizon_s=6600)):
        with pytest.raises(UserError) as err:
            call()
        msg = str(err.value)
        assert "\n" not in msg and "sim.horizon_s" in msg and "6500 s" in msg and "3 bins 06:00:00-07:48:20" in msg
    model = write_model_dir(sc, tmp_path / "model")
    P.write(tmp_path, {"sim.horizon_s": 6600, "sim.neighbors": 1, "sim.dispatch_ratio": 0.5, "eval.episodes": 1,
                       "eval.fleets": [10], "eval.policies": ["MaxWeight"]})
    from sim import evaluate, train
    from sim.ppo.jobs import train_jobs
    from sim.schema import TrainView

    err = stage_error(lambda: evaluate.main(["--params", str(tmp_path / "params.yaml"), "--model-dir", str(model),
                                             "--out", str(tmp_path / "out")]), capsys)
    assert "sim.horizon_s = 6600 s" in err and "6500 s span" in err
    assert not (tmp_path / "out").exists()  # checked before any output is touched
    jobs = train_jobs(P.view(TrainView, {"sim.horizon_s": 6600, "eval.fleets": [10], "sim.neighbors": 1}), model,
                      tmp_path / "ppo", tmp_path / "live", device="cpu")
    with pytest.raises(UserError, match="sim.horizon_s = 6600 s"):
        train.check_jobs(jobs)


# ------------------------------------------------------------------ the env
ENV = dict(fleet=30, neighbors=2, rebalance_interval=100)


@pytest.mark.filterwarnings("ignore:.*Box observation space maximum value is infinity")
def test_check_env_on_a_multi_bin_env():
    sc = _three_bins(4)
    check_env(RebalanceEnv(scenario=sc, horizon_s=6500, **ENV), skip_render_check=True)


def test_the_observation_adds_the_time_of_day_with_bins_only():
    sc = _three_bins(4)
    one = RebalanceEnv(scenario=random_scenario(11, n=4, rate=0.6), horizon_s=2000, obs_due_intervals=2, **ENV)
    assert one.observation_space.shape == (4 * 5,) and one.enc.time_features == 0
    env = RebalanceEnv(scenario=sc, horizon_s=6000, obs_due_intervals=2, **ENV)
    assert env.observation_space.shape == (4 * 5 + 3,) and env.enc.obs_dim == 23
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[-3:], [1.0, 0.0, 0.0], atol=1e-6)  # 06:00 is a quarter of the day
    for _ in range(30):
        obs, *_ = env.step(np.zeros(4, np.int64))
    angle = 2 * np.pi * (6 * H + 3000) / 86_400
    np.testing.assert_allclose(obs[-3:], [np.sin(angle), np.cos(angle), 0.5], atol=1e-6)
    assert env.observation_space.contains(obs)
    # the blocks before the time are the one-bin layout, scaled as ever
    np.testing.assert_allclose(obs[:4] * 30 / 4, env.sim.p[0], rtol=1e-6)
    venv = RebalanceVectorEnv(3, scenario=sc, horizon_s=6000, obs_due_intervals=2, **ENV)
    vobs, _ = venv.reset(seed=0)
    assert vobs.shape == (3, 23) and (vobs[:, -1] == 0).all()


# ------------------------------------------------------------------ waits per bin of arrival
def test_waits_per_bin_of_arrival_by_hand():
    """No vehicles: every passenger waits until T. Two passengers in bin 0, one in bin 1."""
    from sim.runner import run_episodes
    from sim.policies.nopolicy import NoRebalancing

    two = line_scenario([[0, 50], [50, 0]], fleet=0, lam=0.02)
    sc = with_bins(two, ((0, 100), (100, 300)), np.stack([two.lam, two.lam * 2]))
    arr = Arrivals(time=np.array([3, 40, 150], np.int32), origin=np.array([0, 1, 0], np.int32),
                   dest=np.array([1, 0, 1], np.int32))
    (res,) = run_episodes(sc, NoRebalancing(sc, P.policy_config()), [arr], 300, 100)
    assert res.arrivals_by_bin.tolist() == [2, 1]
    assert res.wait_by_bin_s.tolist() == [(300 - 3) + (300 - 40), 300 - 150] and res.total_wait_s == 707
    np.testing.assert_allclose(res.avg_wait_by_bin_min, [557 / 2 / 60, 150 / 60])


@pytest.mark.parametrize("patience_s", [None, 200.0])
def test_waits_per_bin_add_up_to_the_total(patience_s):
    from sim.policies.registry import make_policy
    from sim.runner import run_episodes

    sc = _three_bins(4).with_fleet(25)
    arr = [sample_episode(sc, 6000, episode_seed_sequence(1, e), patience_s) for e in range(3)]
    pol = make_policy("MaxWeight", sc, P.policy_config(neighbors=2))
    res = run_episodes(sc, pol, arr, 6000, 100)  # checks the invariants, the per-passenger waits' sum among them
    py = run_episodes(sc, pol, arr, 6000, 100, compiled=False)
    for r, q, a in zip(res, py, arr):
        assert r.wait_by_bin_s.sum() == r.total_wait_s and r.arrivals_by_bin.sum() == a.count
        assert r.wait_by_bin_s.tolist() == q.wait_by_bin_s.tolist()
        assert r.arrivals_by_bin[2] == 0 and r.wait_by_bin_s[2] == 0
    plain = random_scenario(11, n=4, fleet=25, rate=0.6)
    one = run_episodes(plain, pol, [sample_episode(plain, 2000, episode_seed_sequence(1, 0))], 2000, 100)[0]
    assert one.wait_by_bin_s is None and one.avg_wait_by_bin_min is None


# ------------------------------------------------------------------ the fluid bound
def test_the_bound_of_a_multi_bin_model_is_the_peak_bins():
    from sim import fleets
    from sim.fluid import binned_summary, fleet_bound

    two = line_scenario([[0, 100], [100, 0]], fleet=10, lam=0.02)  # 2 vehicles at this rate (tests/test_fleets.py)
    sc = with_bins(two, ((7 * H, 8 * H), (8 * H, 9 * H), (9 * H, 10 * H)),
                   np.stack([two.lam, two.lam * 3, two.lam * 0]))
    assert fleet_bound(two) == pytest.approx(2.0)
    assert fleet_bound(sc) == pytest.approx(6.0)  # the peak, not the mean rate's 2 x 4/3
    assert fleet_bound(sc, horizon_s=H) == pytest.approx(2.0)  # an episode that ends in the first bin
    assert fleets.resolve(["1x", "1.5x"], sc) == {"1x": 6, "1.5x": 9}
    summary = binned_summary(sc)
    assert summary["peak_bin"] == 1 and summary["min_fleet"] == pytest.approx(6.0)
    assert [b["start"] for b in summary["bins"]] == ["07:00:00", "08:00:00", "09:00:00"]
    assert summary["mean_rate"]["min_fleet"] == pytest.approx(8 / 3)
    assert binned_summary(two) is None


# ------------------------------------------------------------------ evaluate, PPO
def test_evaluate_over_a_multi_bin_model(tmp_path):
    from sim import evaluate

    two = line_scenario([[0, 100], [100, 0]], fleet=10, lam=0.02)
    sc = with_bins(two, ((6 * H, 6 * H + 1000), (6 * H + 1000, 6 * H + 2000)), np.stack([two.lam, two.lam * 3]))
    model = write_model_dir(sc, tmp_path / "model")
    P.write(tmp_path, {"sim.horizon_s": 2000, "sim.neighbors": 1, "sim.dispatch_ratio": 0.5, "eval.episodes": 2,
                       "eval.fleets": ["1.25x"], "eval.policies": ["MaxWeight", "None"]})
    evaluate.main(["--params", str(tmp_path / "params.yaml"), "--model-dir", str(model), "--out", str(tmp_path / "o")])
    met = json.loads((tmp_path / "o" / "metrics.json").read_text())
    s = met["settings"]
    assert s["model"]["bins"] == [{"start": "06:00:00", "end": "06:16:40"}, {"start": "06:16:40", "end": "06:33:20"}]
    assert s["model"]["bins_fluid_bound"]["peak_bin"] == 1 and s["fleet_sizes"] == {"1.25x": 8}  # ceil(1.25 x 6)
    for block in met["fleets"]["8"].values():
        assert len(block["by_bin"]["avg_wait_min"]) == 2 and block["by_bin"]["arrivals"][1] > 0
        assert "by_bin" not in block["paper_episode"]  # the paper's episode keeps its usual keys
    from reports.report_results import bin_wait_figure, bins_section

    section = bins_section(s)
    assert section["decisions"] == 20 and section["peak"]["start"] == "06:16:40" and len(section["rows"]) == 2
    assert "<svg" in bin_wait_figure(met["fleets"]["8"], section, 8)
    assert bins_section({**s, "model": {**s["model"], "bins": None}}) is None


SPEC = dict(alpha=10.0, neighbors=2, dispatch_ratio=0.5, rebalance_interval=100, obs_due_intervals=2,
            evmt_unit="miles", queue_weights="none")


def test_ppo_trains_and_acts_over_two_bins_and_refuses_a_mismatched_model(tmp_path):
    import torch

    from sim.policies.ppo import PPO
    from sim.runner import run_episodes
    from sim.ppo.settings import EnvSpec
    from tests.sim.test_ppo import SMOKE, train

    base = random_scenario(21, n=4, fleet=30, max_tt=250, rate=0.3)
    sc = with_bins(base, ((17 * H, 17 * H + 600), (17 * H + 600, 17 * H + 1200)), np.stack([base.lam, base.lam * 2]))
    spec = EnvSpec(horizon_s=1200, **SPEC)
    smoke = dataclasses.replace(SMOKE, iterations=P.BASE["ppo"]["profiles"]["smoke"]["iterations"])
    summary = train(sc, spec, smoke, tmp_path / "bins", seed=0, log=lambda m: None)
    assert summary["finished"] and summary["state"]["decisions"] == smoke.iterations * smoke.episodes_per_iteration * 12
    blob = torch.load(tmp_path / "bins" / "policy.pt", weights_only=True)
    settings = json.loads(blob["settings"])
    assert settings["bins"] == [[61200, 61800], [61800, 62400]] and settings["obs_dim"] == 4 * 5 + 3
    policy = PPO.load(tmp_path / "bins" / "policy.pt", sc)
    arr = [sample_episode(sc, 1200, episode_seed_sequence(0, e)) for e in range(2)]
    res = run_episodes(sc, policy, arr, 1200, 100, due_intervals=2)
    assert [r.arrivals for r in res] == [a.count for a in arr] and res[0].wait_by_bin_s is not None
    # the same weights on the one-bin model: another observation size, a one-line error
    with pytest.raises(UserError) as err:
        PPO.load(tmp_path / "bins" / "policy.pt", base)
    msg = str(err.value)
    assert "\n" not in msg and "23 values" in msg and "2 bins 17:00:00-17:20:00" in msg and "gives 20" in msg
    # and a policy trained on one bin refuses the binned model
    train(base, dataclasses.replace(spec, horizon_s=1000), smoke, tmp_path / "one", seed=0, log=lambda m: None)
    with pytest.raises(UserError, match=r"trained on observations of 20 values \(demand model of one bin\), but this "
                                        r"demand model gives 23 \(4 zones x 5 blocks \+ 3 time-of-day values"):
        PPO.load(tmp_path / "one" / "policy.pt", sc)


# ------------------------------------------------------------------ replay
def test_replay_over_a_multi_bin_model_is_one_day_per_episode_cut_at_the_horizon():
    from tests.sim.test_replay import D, recorded
    from tests.sim.test_replay import scenario as replay_scenario
    from sim.replay import replay_episodes

    base = replay_scenario()
    sc = with_bins(base, ((8 * H, 8 * H + 50), (8 * H + 50, 8 * H + 100)), np.stack([base.lam, base.lam * 2]))
    eps, info = replay_episodes(recorded(), sc, horizon_s=100)  # the window is the bins' span
    assert info["windows_per_episode"] == 1 and [e.count for e in eps] == [3, 1, 1]
    assert eps[0].time.tolist() == [0, 7, 7] and eps[1].time.tolist() == [99]
    cut, _ = replay_episodes(recorded(), sc, horizon_s=50)
    assert [e.count for e in cut] == [3, 0, 0] and info["days"][0] == D[1].isoformat()  # seconds 99, 50 cut
    with pytest.raises(UserError, match="sim.horizon_s = 200 is longer than the recorded window of 100 s"):
        replay_episodes(recorded(), sc, horizon_s=200)
