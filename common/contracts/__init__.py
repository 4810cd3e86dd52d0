"""The artefacts the stages hand each other, one module per family: where they live, what they hold,
and the one function that writes and the one that reads each.

* :mod:`~common.contracts.demand_model`: the calibrated demand model (``data/model``), written by
  ``pipeline.demand``, read by the simulator; where ``pipeline`` and ``sim`` meet;
* :mod:`~common.contracts.modelling_set`: the service and arrival clock of the modelling set (the funnel,
  ``model.json``);
* :mod:`~common.contracts.waits`: the observed wait to pickup per zone (``results/clean/waits.json``),
  written by ``clean`` on the request clock, read by the fits report;
* :mod:`~common.contracts.fits`: the fit stage's per-zone and per-bin tables and the held-out
  validation, as the fits report reads them;
* :mod:`~common.contracts.training`: a trained policy's folder (``models/ppo/fleet_<m>/seed_<s>``:
  policy, checkpoint, settings, summary) and its training log (``dvclive/train/...``);
* :mod:`~common.contracts.evaluation`: the evaluation's metrics, per-episode table, sample paths and
  the tables beside the paper's (``results/evaluate``), and the one table of metrics that drives them;
* :mod:`~common.contracts.sweep`: the alpha sweep's policies and metrics (``models/sweep``,
  ``results/sweep``).

They import nothing first-party outside :mod:`common`, so the reports read every artefact without
importing the packages that made it.
"""
