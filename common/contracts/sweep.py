"""The alpha sweep's artefacts: its policies and its metrics.

Written by the ``sweep`` stage (:mod:`sim.sweep`); read by the results report.

* ``models/sweep/alpha_<a>/fleet_<m>/seed_<s>/``: one trained policy per alpha and seed, laid out as
  a train-stage run (:mod:`common.contracts.training`); the alpha whose policy is the train stage's
  own (``start`` ``main``) has none here.
* ``results/sweep/metrics.json``: ``{"fleet": m, ["fleet_spec": as written,] "alphas": {"<a>": <a
  policy's block as in the evaluation's metrics, with seeds and across_seeds>}, "baseline":
  <MaxWeight's block>, "settings": {episodes, seed, profile, iterations, warm_iterations, warm_start,
  main_alpha, start: {"<a>": main | warm | scratch}, alphas, training_seeds}}``;
* ``results/sweep/summary.json``: the DVC metric: per alpha (``alpha_<a>``) :data:`SUMMARY_KEYS`.
"""

from __future__ import annotations

from pathlib import Path

from common.errors import UserError
from common.outputs import check_complete
from common.io import read_json, write_json

MODELS = Path("models/sweep")
OUT = Path("results/sweep/metrics.json")
SUMMARY = OUT.with_name("summary.json")
SUMMARY_KEYS = ("avg_wait_min", "evmt_miles", "rel_cost_wait", "rel_evmt")
KEYS = ("fleet", "alphas", "baseline", "settings")


def alpha_dir(alpha: float) -> Path:
    return MODELS / f"alpha_{alpha:g}"


def outputs() -> tuple[Path, Path]:
    return OUT, SUMMARY


def summary(metrics: dict) -> dict:
    return {f"alpha_{a}": {k: m[k] for k in SUMMARY_KEYS} for a, m in metrics["alphas"].items()}


def write(paths: tuple[Path, Path], metrics: dict) -> None:
    """Write the metrics and their summary to ``paths`` (temporaries of :func:`outputs`)."""
    out, summ = paths
    write_json(out, metrics)
    write_json(summ, summary(metrics))


def read(path: Path = OUT) -> dict | None:
    """The sweep's metrics, or None where the sweep has not run."""
    if path == OUT:
        check_complete(*outputs())
    if not path.exists():
        return None
    met = read_json(path)
    if not isinstance(met, dict) or (missing := [k for k in KEYS if k not in met]):
        raise UserError(f"{path}: not the sweep's metrics (expected keys {', '.join(KEYS)})")
    return met
