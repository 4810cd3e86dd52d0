"""Evaluating policies: running them on the same test episodes (:mod:`~sim.evaluation.running`) and
turning the episodes into the metrics of :mod:`common.contracts.evaluation`
(:mod:`~sim.evaluation.metrics`). The ``evaluate`` stage (:mod:`sim.evaluate`) and the sweep use both.
"""
