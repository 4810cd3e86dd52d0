"""The benchmark rebalancing policies of the paper's Section 5.4, behind one interface.

``POLICIES`` maps the names used in params and in ``metrics.json`` to their
classes; :func:`make_policy` builds one for a scenario. See
:mod:`sim.policies.base` for the interface and each module for how the paper
was read.

Neighbourhoods. The paper does not give k. ``sim.neighbors`` defaults to 15
(of 19 other zones): the one published number that pins k is MaxWeight's mean
empty trip, 1.23 mi (fleet 1000) and 1.21 mi (600), and on the paper-like
scenario k = 15 gives 1.17-1.19 mi (k = 10: 0.85, k = 19: 1.5). Small k also
starves MaxWeight: with k = 5 whole neighbourhoods of pickup-heavy zones run dry
and its average wait at fleet 1000 exceeds 30 minutes, against the paper's 0.56.
"""

from __future__ import annotations

from sim.policies.backpressure import BackPressure
from sim.policies.base import Decision, DecisionBatch, Policy, PolicyConfig
from sim.policies.costsensitive import CostSensitive
from sim.policies.maxweight import MaxWeight
from sim.policies.nopolicy import NoRebalancing
from sim.policies.proportional import Proportional
from sim.scenario import Scenario

POLICIES: dict[str, type[Policy]] = {
    "MaxWeight": MaxWeight,
    "BackPressure": BackPressure,
    "Proportional": Proportional,
    "CostSensitive": CostSensitive,
    "None": NoRebalancing,
}


def make_policy(name: str, scenario: Scenario, config: PolicyConfig | None = None) -> Policy:
    from pipeline.errors import PipelineError

    try:
        cls = POLICIES[name]
    except KeyError:
        raise PipelineError(f"unknown policy {name!r}; expected one of {', '.join(POLICIES)}") from None
    return cls(scenario, config)


__all__ = [
    "POLICIES", "BackPressure", "CostSensitive", "Decision", "DecisionBatch", "MaxWeight", "NoRebalancing",
    "Policy", "PolicyConfig", "Proportional", "make_policy",
]
