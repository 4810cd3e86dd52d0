"""The rebalancing policies: the benchmarks of the paper's Section 5.4 and PPO, behind one interface.

Every module of this package except ``base``, ``kernels`` and ``registry``
holds one policy, which registers itself by its ``name`` when imported (see
:mod:`sim.policies.base`). :mod:`sim.policies.registry` imports them all, so
adding a policy is adding a module: params validation (``check_names``),
evaluation and both reports find it there. Importing this package itself
imports no policy, so a stage that needs only MaxWeight and PPO (``train``)
depends on those modules only and is not rerun when a policy is added.

Neighbourhoods. The paper does not give k. ``sim.neighbors`` defaults to
``min(30, n-1)``, the authors' final configurations: 30, capped at the network's
size, so every other zone of the paper's 20 (k = 19) and 30 of the whole
network's 64. On the paper's own demand and distances k = 19 comes close to the
paper's MaxWeight and Proportional trip statistics, and a smaller k does not
(docs/paper.md has the figures). Small k starves MaxWeight: whole
neighbourhoods of pickup-heavy zones run dry.
"""

from __future__ import annotations

from sim.policies.base import Decision, DecisionBatch, Policy, PolicyConfig

__all__ = ["Decision", "DecisionBatch", "Policy", "PolicyConfig"]
