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
over the active episodes. Any policy works through it, and may call a numba
kernel of its own from there. The paper's benchmarks also set ``kernel``, a
compiled function of one fixed signature (:mod:`sim.policies.kernels`), and
``kernel_params()``, its float parameters, which lets
:func:`sim.runner.run_episodes` run whole episodes in compiled code without
returning to Python; the kernel is defined in the policy's own module, so a
compiled policy is one file too. A learned policy (``PPO``) implements
``decide_batch`` like any other.

Registry. A subclass that sets ``name`` registers itself under that name in
:data:`REGISTRY` when its module is imported; :mod:`sim.policies` imports
every module of the package, so a new policy is one new module. The name is
what params (``eval.policies``), ``metrics.json`` and both reports use.
``color`` (optional) is its colour in the reports (the evaluation writes it into its metrics).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from sim.scenario import Scenario
from sim.schema import SimParams


@dataclass(frozen=True)
class PolicyConfig:
    """What a policy is built with: the ``sim`` params section (k of Neighbor(i) and each benchmark's own
    keys), and for a learned policy where its weights are and which training seed's it loads."""

    sim: SimParams
    models_dir: str = "models"  # PPO: <models_dir>/ppo/fleet_<m>/seed_<s>/policy.pt
    seed: int | None = None  # the training seed of a learned policy
    alpha: float | None = None  # the run's alpha: a learned policy trained at another is refused (None: not checked)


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


#: Policy classes by name, in the order their modules were imported (see the module docstring).
REGISTRY: dict[str, type[Policy]] = {}


class Policy:
    """Base class: subclasses set ``name`` and implement ``decide`` (or ``decide_batch``)."""

    name: ClassVar[str] = "?"
    color: ClassVar[str | None] = None
    learned: ClassVar[bool] = False  # True: needs trained weights (under PolicyConfig.models_dir)
    kernel: ClassVar = None  # a compiled policy's cfunc (sim.policies.kernels)

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "name" in cls.__dict__:
            if cls.name in REGISTRY and REGISTRY[cls.name] is not cls:
                raise TypeError(f"two policies are named {cls.name!r}: {REGISTRY[cls.name]} and {cls}")
            REGISTRY[cls.name] = cls
    due_intervals: int = 0  # look-ahead the policy needs in Decision.due (the runner provides at least this)
    uses_neighbors: ClassVar[bool] = True

    def __init__(self, scenario: Scenario, config: PolicyConfig):
        self.scenario = scenario
        self.config = config
        self.n = scenario.n
        k = scenario.neighbor_count(config.sim.neighbors)
        self.nbr = scenario.neighbors(k if self.uses_neighbors else min(k, self.n - 1))

    def kernel_params(self) -> np.ndarray:
        """Float parameters of the compiled kernel (``kernel``), in the kernel's order."""
        return np.zeros(0)

    def reset(self) -> None:
        """Called before a run of episodes (clears per-run diagnostics)."""

    def decide(self, d: Decision) -> np.ndarray:
        raise NotImplementedError

    def play(self, sim, clip: bool = False) -> bool:
        """Play the episodes of ``sim`` (a :class:`sim.core.BatchSim`) to their horizon by itself, in compiled
        code of its own, and return True; or return False and be asked decision by decision (the default)."""
        return False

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
