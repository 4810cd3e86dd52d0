"""The one interface every rebalancing policy implements.

At each decision step t the simulator hands a policy the decision state of
each episode (:class:`Decision`, or a :class:`DecisionBatch` of B of them):

* ``p[i]``: passengers still waiting at node i after matching
  (= max(p_i - v_i, 0) in the paper's pre-matching notation);
* ``v[i]``: idle vehicles at node i after matching, i.e. the spare
  max(v_i - p_i, 0) that may be dispatched;
* ``in_transit[i]``: vehicles (occupied or empty) on their way to node i;
* ``due[k, i]``: those of them arriving in decision interval k + 1
  (steps t + k*Delta + 1 .. t + (k+1)*Delta), k = 0 .. K-1;

plus, fixed for the run, the scenario (t_ij ``tt``, d_ij ``dist``) and
``neighbors`` (row i: Neighbor(i), the k nearest nodes by travel time).

The policy returns the integer matrix y (y[i, j] empty vehicles sent from i to
j) with y >= 0, y_ii = 0 and sum_j y_ij <= v_i. The simulator checks this and
raises :class:`~sim.core.InvalidActionError` on a violation.

``decide_batch`` is what the simulator calls; the default loops ``decide``
over the active episodes. A policy with a numba kernel also sets
``kernel_code``, which lets :func:`sim.runner.run_episodes` run whole episodes
without returning to Python. A learned policy (``PPO``) implements
``decide_batch`` and is plugged into :func:`sim.evaluate.evaluate` like any
other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from sim.scenario import Scenario


@dataclass(frozen=True)
class PolicyConfig:
    """Settings the benchmark policies read (from the ``sim`` params section)."""

    neighbors: int = 15  # k of Neighbor(i)
    interval_s: int = 100  # Delta, the rebalancing interval
    due_intervals: int = 3  # K, the look-ahead of Decision.due
    backpressure_scale_miles: float = 1.0  # beta of f(v) = beta * ln(1 + v)
    costsensitive_time_limit_s: float = 2.0  # HiGHS time limit per decision
    costsensitive_lookahead_intervals: int = 1  # H: CostSensitive counts vehicles due within H intervals

    @classmethod
    def from_params(cls, sim) -> PolicyConfig:
        return cls(
            neighbors=sim.neighbors, interval_s=sim.rebalance_interval, due_intervals=sim.obs_due_intervals,
            backpressure_scale_miles=sim.backpressure_scale_miles,
            costsensitive_time_limit_s=sim.costsensitive_time_limit_s,
            costsensitive_lookahead_intervals=sim.costsensitive_lookahead_intervals,
        )


@dataclass(frozen=True)
class Decision:
    """Decision state of one episode (see the module docstring)."""

    t: int
    p: np.ndarray
    v: np.ndarray
    in_transit: np.ndarray
    due: np.ndarray
    fleet: int


@dataclass(frozen=True)
class DecisionBatch:
    """Decision states of B episodes; ``active[b]`` is False once episode b has ended."""

    t: np.ndarray  # (B,)
    p: np.ndarray  # (B, n)
    v: np.ndarray  # (B, n)
    in_transit: np.ndarray  # (B, n)
    due: np.ndarray  # (B, K, n)
    fleet: int
    active: np.ndarray = field(default=None)  # (B,) bool

    @property
    def batch_size(self) -> int:
        return self.p.shape[0]

    def episode(self, b: int) -> Decision:
        return Decision(
            t=int(self.t[b]), p=self.p[b], v=self.v[b], in_transit=self.in_transit[b], due=self.due[b],
            fleet=self.fleet,
        )


class Policy:
    """Base class: subclasses set ``name`` and implement ``decide`` (or ``decide_batch``)."""

    name: ClassVar[str] = "?"
    kernel_code: ClassVar[int | None] = None
    due_intervals: int = 0  # look-ahead the policy needs in Decision.due (the runner provides at least this)
    uses_neighbors: ClassVar[bool] = True

    def __init__(self, scenario: Scenario, config: PolicyConfig | None = None):
        self.scenario = scenario
        self.config = config or PolicyConfig()
        self.n = scenario.n
        k = self.config.neighbors if self.uses_neighbors else min(self.config.neighbors, self.n - 1)
        self.nbr = scenario.neighbors(k)

    def reset(self) -> None:
        """Called before a run of episodes (clears per-run diagnostics)."""

    def decide(self, d: Decision) -> np.ndarray:
        raise NotImplementedError

    def decide_batch(self, db: DecisionBatch) -> np.ndarray:
        y = np.zeros((db.batch_size, self.n, self.n), np.int64)
        for b in range(db.batch_size):
            if db.active is None or db.active[b]:
                y[b] = self.decide(db.episode(b))
        return y

    def diagnostics(self) -> dict[str, int | float]:
        """Deterministic per-run counters worth reporting (e.g. solver fallbacks)."""
        return {}


def moves_to_y(moves: np.ndarray, n: int) -> np.ndarray:
    """Dense y from rows (origin, destination, count) (how the compiled kernels answer)."""
    flat = np.bincount(moves[:, 0] * n + moves[:, 1], weights=moves[:, 2], minlength=n * n)
    return np.rint(flat).astype(np.int64).reshape(n, n)
