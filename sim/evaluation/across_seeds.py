"""Statistics across training seeds: is a learned policy's result a property of the method, or of one run?

A learned policy is trained once per seed (``ppo.seeds``) and every seed's policy runs on the
same E test episodes as the baseline (common random numbers), so a metric is an S x E matrix
X[s, e]. Following Agarwal et al. (2021, "Deep RL at the edge of the statistical precipice";
their library is rliable), :func:`across_seeds` reports, per metric:

* ``mean``: the mean over seeds and episodes;
* ``ci95_seeds``: the 95% bootstrap interval of the mean of the S seed means, resampling seeds
  (what another training run would give; with 2 or 3 seeds it cannot be narrower than the spread of
  the seeds, and it is coarse: 2 seeds have 3 distinct resamples, 3 seeds 10);
* ``ci95_seeds_episodes``: the two-way bootstrap interval of the grand mean, resampling seeds and
  episodes independently (Owen's pigeonhole bootstrap: both the training run and the passengers
  are random draws); with one seed, over episodes only;
* ``iqm``: the interquartile mean of the S x E scores (``scipy.stats.trim_mean``, 25% each side);
* ``prob_improvement``: rliable's probability of improvement over the baseline, P(X < Y) for a
  score X of a random seed's episode and Y of the baseline's (lower is better here): per seed the
  Mann-Whitney U statistic over the E x E pairs, divided by E^2 (ties count one half), then
  averaged over seeds;
* ``vs_baseline``: the paired difference X[s, e] - Y[e] (the same passengers), its mean and its
  two-way bootstrap interval; an interval below 0 says the policy beats the baseline across
  training seeds and passengers;
* ``vs_policies``: the same paired difference against every other untrained policy of the
  evaluation, by name (the baseline among them), with ``beats`` as ``beats_baseline`` says: the
  learned policy against the strongest benchmark, not only against the paper's.

The intervals are percentile intervals from ``scipy.stats.bootstrap`` (:data:`RESAMPLES`
resamples, a fixed generator: the same inputs give the same bytes). The percentile method
is used because the bias-corrected one needs jackknife values that 2 or 3 seeds cannot give.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from common.io import metric

#: The metrics the across-seed statistics are computed for (lower is better for each).
KEYS = ("total_wait_min", "avg_wait_min", "evmt_miles")
RESAMPLES = 4000
CONFIDENCE = 0.95
BOOTSTRAP_SEED = 20_240_521  # any fixed value: the intervals are part of the stage's deterministic outputs


def _interval(res) -> list[float] | None:
    lo, hi = res.confidence_interval
    return None if not (np.isfinite(lo) and np.isfinite(hi)) else [metric(lo), metric(hi)]


def ci_seeds(x: np.ndarray) -> list[float] | None:
    """Bootstrap interval of the mean of the seed means (resampling seeds); None for one seed."""
    means = np.asarray(x, float).mean(axis=1)
    if len(means) < 2 or np.ptp(means) == 0:
        return None if len(means) < 2 else [metric(means[0]), metric(means[0])]
    res = stats.bootstrap((means,), np.mean, n_resamples=RESAMPLES, confidence_level=CONFIDENCE,
                          method="percentile", rng=np.random.default_rng(BOOTSTRAP_SEED))
    return _interval(res)


def ci_seeds_episodes(x: np.ndarray) -> list[float] | None:
    """Two-way bootstrap interval of the grand mean of ``x`` (seeds x episodes), resampling both."""
    x = np.asarray(x, float)
    s, e = x.shape
    if s * e < 2:
        return None
    if np.ptp(x) == 0:
        return [metric(x.flat[0]), metric(x.flat[0])]

    common = dict(n_resamples=RESAMPLES, confidence_level=CONFIDENCE, method="percentile",
                  rng=np.random.default_rng(BOOTSTRAP_SEED))
    if s == 1 or e == 1:  # one training run (or one episode): only the other axis can be resampled
        return _interval(stats.bootstrap((x.ravel(),), np.mean, **common))

    def grand_mean(si, ei, axis=-1):
        # Resampled seed and episode indices, a batch of resamples at once: the mean of each S x E block.
        si, ei = si.astype(np.intp), ei.astype(np.intp)
        return x[si[..., :, None], ei[..., None, :]].mean(axis=(-2, -1))

    res = stats.bootstrap((np.arange(s), np.arange(e)), grand_mean, paired=False, vectorized=True, **common)
    return _interval(res)


def prob_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X < Y): a random episode's score of a random seed below a random episode's of the baseline."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    per_seed = [stats.mannwhitneyu(y, xs, alternative="two-sided").statistic / (len(xs) * len(y)) for xs in x]
    return metric(np.mean(per_seed))


def paired(x: dict[str, np.ndarray], y: dict[str, np.ndarray]) -> dict:
    """``{key: {"mean", "ci95"}}`` of X[s, e] - Y[e] for each of :data:`KEYS`, and ``beats``: whether the
    intervals of total wait and EVMT lie below 0."""
    out: dict = {}
    for key in KEYS:
        d = np.asarray(x[key], float) - np.asarray(y[key], float)[None, :]
        out[key] = {"mean": metric(d.mean()), "ci95": ci_seeds_episodes(d)}
    below = [(out[k]["ci95"] or [0.0, 0.0])[1] < 0 for k in ("total_wait_min", "evmt_miles")]
    out["beats"] = {"total_wait_min": below[0], "evmt_miles": below[1], "both": all(below)}
    return out


def across_seeds(x: dict[str, np.ndarray], y: dict[str, np.ndarray] | None, seeds: list[int],
                 others: dict[str, dict[str, np.ndarray]] | None = None) -> dict:
    """The statistics of the module docstring for ``x[key]`` (seeds x episodes) against the baseline
    ``y[key]`` (episodes; None without a baseline) and against each of ``others`` (name: its episodes)."""
    out: dict = {"seeds": list(seeds), "episodes": int(next(iter(x.values())).shape[1]),
                 "mean": {}, "ci95_seeds": {}, "ci95_seeds_episodes": {}, "iqm": {}}
    if y is not None:
        out["prob_improvement"], out["vs_baseline"] = {}, {}
    for key in KEYS:
        m = np.asarray(x[key], float)
        out["mean"][key] = metric(m.mean())
        out["ci95_seeds"][key] = ci_seeds(m)
        out["ci95_seeds_episodes"][key] = ci_seeds_episodes(m)
        out["iqm"][key] = metric(stats.trim_mean(m.ravel(), 0.25))
        if y is not None:
            base = np.asarray(y[key], float)
            d = m - base[None, :]
            out["prob_improvement"][key] = prob_improvement(m, base)
            out["vs_baseline"][key] = {"mean": metric(d.mean()), "ci95": ci_seeds_episodes(d)}
    if y is not None:
        below = [(out["vs_baseline"][k]["ci95"] or [0.0, 0.0])[1] < 0 for k in ("total_wait_min", "evmt_miles")]
        out["beats_baseline"] = {"total_wait_min": below[0], "evmt_miles": below[1], "both": all(below)}
    if others:
        out["vs_policies"] = {name: paired(x, cols) for name, cols in others.items()}
    return out
