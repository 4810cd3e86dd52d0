"""The training seeds of a stage's runs (the statistics across them are :mod:`sim.evaluation.across_seeds`)."""

from __future__ import annotations


def training_seeds(seed: int, count: int) -> list[int]:
    """The training seeds of ``count`` runs: the top-level ``seed`` first, then ``seed + 1``, ..."""
    return [seed + i for i in range(count)]
