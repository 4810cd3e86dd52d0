"""From episodes to the evaluation's metric blocks (:mod:`common.contracts.evaluation`).

Values are means over the test episodes. ``avg_wait_min`` is the total wait of all arrivals (served
passengers: arrival to matching; those still waiting at the horizon: arrival to T) divided by the
arrivals, as in the paper (cost of waiting = average wait x passengers). The relative metrics are
per-episode ratios to MaxWeight on the same passengers, then averaged (None without MaxWeight, or
where MaxWeight has no EVMT). ``ci95`` is the t-interval of the mean across episodes (None for one
episode); a learned policy trained on several seeds gets the two-way bootstrap interval over seeds and
episodes, its per-seed blocks and the statistics across seeds (:mod:`sim.evaluation.across_seeds`).
"""

from __future__ import annotations

import math

import numpy as np

from common.contracts.evaluation import BASELINE, BY_NAME, keys, paper_episode_keys
from common.io import metric
from sim.episode import EpisodeResult
from sim.evaluation.running import Run


def _patience(results: list[EpisodeResult]) -> bool:
    return bool(results) and bool(results[0].patience)


def _ci95(x: np.ndarray) -> list[float] | None:
    if len(x) < 2 or not np.isfinite(x).all():
        return None
    from scipy.stats import t as student_t

    half = float(student_t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    m = float(x.mean())
    return [metric(m - half), metric(m + half)]


def _ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b > 0, a / b, np.nan)


def per_episode(run: Run, base: Run | None) -> dict[str, np.ndarray]:
    """Every metric of a run's block, one value per test episode."""
    patience = _patience(run.results)
    cols = {k: np.array([r.scalars()[k] for r in run.results], dtype=float) for k in keys(patience, "episode")}
    if base is None:
        nan = np.full(len(run.results), np.nan)
        cols["rel_cost_wait"], cols["rel_evmt"] = nan, nan.copy()
    else:
        cols["rel_cost_wait"] = _ratio(np.array([r.total_wait_s for r in run.results], float),
                                       np.array([r.total_wait_s for r in base.results], float))
        cols["rel_evmt"] = _ratio(cols["evmt_miles"], np.array([r.evmt_miles for r in base.results], float))
    return {k: cols[k] for k in keys(patience)}


def paper_episode(res: EpisodeResult, base: EpisodeResult | None) -> dict:
    """The paper's own test episode, with the paper's relative columns against MaxWeight on it."""
    s = res.scalars()
    s["rel_cost_wait"] = res.total_wait_s / base.total_wait_s if base and base.total_wait_s > 0 else None
    s["rel_evmt"] = res.evmt_miles / base.evmt_miles if base and base.evmt_miles > 0 else None
    out = {}
    for k in paper_episode_keys(bool(res.patience)):
        v = s[k]
        out[k] = None if v is None else (metric(float(v)) if isinstance(v, float) or BY_NAME[k].relative else v)
    return out


def _means(cols: dict[str, np.ndarray]) -> dict:
    """The mean of each column (over episodes, or seeds x episodes); None where a value is not finite."""
    return {key: metric(float(c.mean())) if np.isfinite(c).all() else None for key, c in cols.items()}


def by_bin(results: list[EpisodeResult]) -> dict | None:
    """With time bins, per bin of arrival (the bins the horizon reaches): the mean arrivals and the mean
    over episodes of the average wait of those passengers; None with one bin."""
    if not results or results[0].arrivals_by_bin is None:
        return None
    arrivals = np.mean([r.arrivals_by_bin for r in results], axis=0)
    wait = np.mean([r.avg_wait_by_bin_min for r in results], axis=0)
    return {"arrivals": [metric(float(x)) for x in arrivals], "avg_wait_min": [metric(float(x)) for x in wait]}


def run_block(run: Run, base: Run | None) -> tuple[dict, dict[str, np.ndarray]]:
    """The block of one run (means, ci95, solver, paper_episode, by_bin) and its per-episode columns."""
    cols = per_episode(run, base)
    m: dict = _means(cols)
    m["episodes"] = len(run.results)
    m["ci95"] = {key: _ci95(c) for key, c in cols.items()}
    if (bins := by_bin(run.results)) is not None:
        m["by_bin"] = bins
    if run.diagnostics:
        m["solver"] = run.diagnostics
    if run.paper is not None:
        m["paper_episode"] = paper_episode(run.paper, base.paper if base else None)
    return m, cols


def seeded_block(runs: list[Run], base: Run | None, base_cols: dict | None, others: dict | None = None) -> dict:
    """A learned policy trained on several seeds: the pooled block, ``seeds`` and ``across_seeds``.

    The pooled values are means over seeds and episodes, their ci95 the two-way bootstrap interval
    over seeds and episodes (:mod:`sim.evaluation.across_seeds`); ``paper_episode`` is the mean over seeds.
    """
    from sim.evaluation.across_seeds import across_seeds, ci_seeds_episodes

    per_seed = [(run.seed, *run_block(run, base)) for run in runs]
    stacked = {key: np.stack([cols[key] for _, _, cols in per_seed]) for key in per_seed[0][2]}
    seeds = [{"seed": seed, **pm} for seed, pm, _ in per_seed]
    if len(runs) == 1:  # one seed: its own block (t-intervals across episodes), and the same lists
        return {**per_seed[0][1], "seeds": seeds,
                "across_seeds": across_seeds(stacked, base_cols, [runs[0].seed], others)}
    m: dict = _means(stacked)
    m["episodes"] = len(runs[0].results)
    m["ci95"] = {key: (ci_seeds_episodes(x) if np.isfinite(x).all() else None) for key, x in stacked.items()}
    if (bins := by_bin([r for run in runs for r in run.results])) is not None:  # pooled over seeds and episodes
        m["by_bin"] = bins
    papers = [pm["paper_episode"] for _, pm, _ in per_seed if "paper_episode" in pm]
    if len(papers) == len(per_seed) and papers:
        m["paper_episode"] = {k: (None if any(p[k] is None for p in papers) else metric(np.mean([p[k] for p in papers])))
                              for k in papers[0]}
    m["seeds"] = seeds
    m["across_seeds"] = across_seeds(stacked, base_cols, [seed for seed, _, _ in per_seed], others)
    return m


def metrics(runs: list[Run], settings: dict) -> dict:
    """``{"fleets": {"<m>": {"<policy>": <block>}}, "settings": settings}``."""
    out: dict = {"fleets": {}}
    for fleet in dict.fromkeys(r.fleet for r in runs):
        group = [r for r in runs if r.fleet == fleet]
        base = next((r for r in group if r.policy == BASELINE and r.seed is None), None)
        base_cols = per_episode(base, base) if base is not None else None
        # every untrained policy's episodes, for the learned policies' paired differences against each
        others = {r.policy: per_episode(r, base) for r in group if r.seed is None}
        entry = {}
        for name in dict.fromkeys(r.policy for r in group):
            of_name = [r for r in group if r.policy == name]
            entry[name] = run_block(of_name[0], base)[0] if of_name[0].seed is None else \
                seeded_block(of_name, base, base_cols, others)
        out["fleets"][str(fleet)] = entry
    out["settings"] = settings
    return out


def episode_rows(runs: list[Run]) -> list[tuple]:
    """(fleet, policy, seed, episode, scalars) per test episode, as ``episodes.csv`` lists them."""
    return [(run.fleet, run.policy, run.seed, e, res.scalars()) for run in runs for e, res in enumerate(run.results)]


def sample_paths(runs: list[Run], zone_ids, interval_s: int) -> dict[str, np.ndarray]:
    """p_i and v_i at every decision of test episode 0 per fleet and policy (a learned policy's first seed)."""
    decisions = max((r.results[0].decisions for r in runs), default=0)
    arrays = {"zone_ids": np.array(zone_ids, np.int64), "decision_t": np.arange(decisions, dtype=np.int64) * interval_s}
    for run in runs:
        if f"p/{run.fleet}/{run.policy}" in arrays:
            continue
        arrays[f"p/{run.fleet}/{run.policy}"] = run.results[0].samples_p
        arrays[f"v/{run.fleet}/{run.policy}"] = run.results[0].samples_v
    return arrays
