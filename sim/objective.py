"""The paper's objective, in one place: the PPO reward and the cost its checkpoints are chosen by.

The paper's reward (Section 3.2, eq. reward) for a decision is

    R = -sum_i p_i - alpha * EVMT,

EVMT being the empty miles the decision dispatches. We take the first term as
the mean post-matching queue over the decision's interval of Delta seconds, so
by Little's law the rewards of an episode sum to

    -(total passenger-seconds of waiting) / Delta - alpha * EVMT_episode,

and the episode's cost, the negated return, is what training minimises and
what checkpoint selection compares. :class:`Objective` computes both from the
same weights, so the two cannot drift apart.

Units (``reward`` params). The paper's equation writes EVMT in miles and an
unweighted sum of queues (``evmt_unit: miles``, ``queue_weights: none``). The
authors' environment instead divides EVMT by the largest row sum of the
distance matrix (``np.linalg.norm(d, ord=inf)``, 39.57 mi on the paper's
table: ``evmt_unit: max_row_sum``) and weights zone i's queue by its share of
all arrivals, w_i = sum_j lambda_ij / sum_ij lambda_ij (``queue_weights:
arrival_share``), so its alpha weighs EVMT against waiting on another scale:
alpha = 100 there is not alpha = 100 in miles. See ``paper/README.md``. With time
bins (:mod:`sim.scenario`) the shares come from the day's mean rate, the same
weights at every hour, so that the reward's scale does not jump between bins.

Impatient passengers (``sim.patience_s``). ``reward.abandon_weight`` w adds
-w per rider who leaves unserved during the decision's interval, so the
episode's cost gains w * (riders abandoned). A rider who leaves stops adding
to the queue term, so with w = 0 losing riders looks cheap; w says what one
is worth in the reward's units. Without patience nobody leaves and w has no effect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EVMT_UNITS = ("miles", "max_row_sum")
QUEUE_WEIGHTS = ("none", "arrival_share")


@dataclass(frozen=True, eq=False)
class Objective:
    """alpha, Delta (s), the EVMT unit in miles, the queue weights w_i (None: sum_i p_i), the abandonment weight."""

    alpha: float
    interval_s: int
    evmt_unit_miles: float = 1.0
    queue_weights: np.ndarray | None = None
    abandon_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")
        if self.interval_s <= 0:
            raise ValueError(f"the rebalancing interval must be > 0 s, got {self.interval_s}")
        if not self.evmt_unit_miles > 0:
            raise ValueError(f"the EVMT unit must be > 0 miles, got {self.evmt_unit_miles}")
        if not self.abandon_weight >= 0:
            raise ValueError(f"abandon_weight must be >= 0, got {self.abandon_weight}")

    @classmethod
    def for_scenario(cls, scenario, alpha: float, interval_s: int, evmt_unit: str = "miles",
                     queue_weights: str = "none", abandon_weight: float = 0.0) -> Objective:
        """The objective of a reading (see the module docstring) on ``scenario``'s demand and distances."""
        if evmt_unit not in EVMT_UNITS or queue_weights not in QUEUE_WEIGHTS:
            raise ValueError(f"unknown reading evmt_unit={evmt_unit!r}, queue_weights={queue_weights!r}")
        unit = float(np.abs(scenario.dist).sum(axis=1).max()) if evmt_unit == "max_row_sum" else 1.0
        w = None
        if queue_weights == "arrival_share":
            w = scenario.lam.sum(axis=1) / scenario.lam.sum()
        return cls(float(alpha), int(interval_s), unit, w, float(abandon_weight))

    @property
    def weighted(self) -> bool:
        return self.queue_weights is not None

    def reward(self, queue_mean: np.ndarray, evmt_miles: np.ndarray, abandoned=0) -> np.ndarray:
        """Reward of one decision: the (weighted) mean queue over its interval, the empty miles it sent and
        the riders who left unserved in the interval."""
        r = -queue_mean - self.alpha * (evmt_miles / self.evmt_unit_miles)
        # Skipped at w = 0: nothing to add, and no array to allocate per decision.
        return r - self.abandon_weight * np.asarray(abandoned) if self.abandon_weight else r

    def episode_cost(self, wait_s: float, evmt_miles: float, abandoned: float = 0) -> float:
        """The negated sum of an episode's rewards, from its (weighted) passenger-seconds, EVMT (miles) and
        riders abandoned."""
        cost = wait_s / self.interval_s + self.alpha * (evmt_miles / self.evmt_unit_miles)
        return cost + self.abandon_weight * abandoned if self.abandon_weight else cost
