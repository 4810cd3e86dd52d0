"""Checkpoint selection's yardstick: a policy's cost on validation episodes, beside MaxWeight's.

Validation passengers come from seeds apart from the test episodes' (``ppo.validation_seed``), drawn
with the training's patience, so checkpoints are chosen on the riders the policy is trained for.
The cost is the negated episode return (:meth:`sim.objective.Objective.episode_cost`).
"""

from __future__ import annotations

import numpy as np


def arrivals(scenario, spec, episodes: int, seed: int) -> list:
    from sim.arrivals import episode_seed_sequence, sample_episode

    return [sample_episode(scenario, spec.horizon_s, episode_seed_sequence(seed, e), spec.patience_s)
            for e in range(episodes)]


def score(scenario, policy, episodes: list, spec) -> dict:
    """Mean average wait, total wait, EVMT and cost of ``policy`` over the validation ``episodes``."""
    from sim.runner import run_episodes

    res = run_episodes(scenario, policy, episodes, spec.horizon_s, spec.rebalance_interval,
                       due_intervals=spec.obs_due_intervals, queue_weights=spec.objective(scenario).queue_weights)
    return score_results(scenario, res, spec)


def score_results(scenario, res: list, spec) -> dict:
    """:func:`score` of episodes already run (their :class:`sim.episode.EpisodeResult`)."""
    objective = spec.objective(scenario)
    wait = float(np.mean([r.total_wait_min for r in res]))
    evmt = float(np.mean([r.evmt_miles for r in res]))
    cost_wait_s = float(np.mean([r.weighted_wait_s for r in res])) if objective.weighted else wait * 60.0
    abandoned = float(np.mean([r.abandoned for r in res]))
    return {
        "avg_wait_min": float(np.mean([r.avg_wait_min for r in res])),
        "total_wait_min": wait,
        "evmt_miles": evmt,
        "cost": objective.episode_cost(cost_wait_s, evmt, abandoned),
    }


def beats(val: dict, baseline: dict) -> bool:
    """Below the baseline on total wait and on EVMT at once."""
    return val["total_wait_min"] < baseline["total_wait_min"] and val["evmt_miles"] < baseline["evmt_miles"]
