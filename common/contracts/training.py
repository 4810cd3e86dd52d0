"""A trained PPO policy's folder and its training log: where they are and what they hold.

Written by the ``train`` stage (and the ``sweep`` stage for its alphas), through :mod:`sim.ppo`;
read by the policy (:mod:`sim.policies.ppo`), the sweep and the results report.

``<root>/fleet_<m>/seed_<s>/`` (``root``: ``models/ppo``, or ``models/sweep/alpha_<a>``):

* ``policy.pt``: the kept policy (the checkpoint of the lowest validation cost): a torch file of
  tensors and plain values only (``torch.load(..., weights_only=True)``): ``format``, ``digest``,
  ``settings`` (the JSON of ``config.json``), ``agent`` (the networks' state), ``obs_dim`` (the
  size of the observation it acts on), ``obs_rms`` (the observation normaliser), ``iteration``, ``validation`` (JSON of the validation figures);
* ``checkpoint.pt``: the resumable state of the run (weights, optimiser, generator, normalisers,
  the logged history), read back only by the training itself;
* ``config.json``: :data:`SETTINGS_KEYS`, everything that determines the run (its digest is
  ``policy.pt``'s and ``checkpoint.pt``'s ``digest``);
* ``summary.json``: written when the run is complete: ``state`` (:data:`STATE_KEYS`), ``baseline``
  (MaxWeight on the validation episodes), ``digest``, ``finished``.

``<root's parent>/.training/<root's name>/.../seed_<s>.run-<digest>/``: where a run of new settings trains
until it has finished (:func:`work_stem`), outside the stage's DVC outputs, so that a killed run leaves
them as they were (``dvc status`` clean) and its next start resumes there; the temporaries of the
run's output set lie beside it.

``dvclive/train/fleet_<m>/seed_<s>/``: DVCLive's log of the train stage's runs, one TSV per curve
under ``plots/metrics`` (:data:`CURVES`, step = iteration - 1), ``metrics.json`` (the last row) and
``params.yaml`` (the run's settings).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

from common.errors import UserError
from common.io import dumps_json, read_json

MODELS = Path("models/ppo")          # the train stage's policies
LIVE = Path("dvclive/train")          # their training logs
POLICY, CHECKPOINT, CONFIG, SUMMARY = "policy.pt", "checkpoint.pt", "config.json", "summary.json"

#: What ``config.json`` records (``init``: a warm start's policy; ``bins``, ``obs_dim``: with time bins).
SETTINGS_KEYS = ("config", "spec", "seed", "fleet", "zones", "scenario")
#: ``summary.json``'s ``state``: the run's counters.
STATE_KEYS = ("iteration", "elapsed_s", "best_cost", "best_iteration", "first_beat_s", "first_beat_iteration",
              "decisions")
#: The logged curves: per iteration, and (``val_*``) at each checkpoint.
CURVES = ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "episode_reward", "avg_wait_min",
          "evmt_miles", "rebalance_trips", "decisions_per_s", "elapsed_s", "val_avg_wait_min", "val_evmt_miles",
          "val_cost", "val_beats_maxweight")


def run_dir(root: str | Path, fleet: int, seed: int) -> Path:
    """The folder of the training run of (fleet, seed) under ``root``."""
    return Path(root) / f"fleet_{fleet}" / f"seed_{seed}"


WORK = ".training"  # the work area's folder, beside the root of the runs' folders


def work_stem(root: str | Path, run: str | Path) -> Path:
    """Where the run in folder ``run`` (under ``root``: ``models/ppo``, ``models/sweep``) trains when its
    settings are new, less the ``.run-<digest>`` that names the settings: the same path under
    ``<root's parent>/.training/<root's name>``."""
    root = Path(root)
    return root.parent / WORK / root.name / Path(run).relative_to(root)


@dataclass(frozen=True)
class RunFiles:
    """The files of one training run."""

    dir: Path

    @property
    def policy(self) -> Path:
        return self.dir / POLICY

    @property
    def checkpoint(self) -> Path:
        return self.dir / CHECKPOINT

    @property
    def config(self) -> Path:
        return self.dir / CONFIG

    @property
    def summary(self) -> Path:
        return self.dir / SUMMARY


def run_files(root: str | Path, fleet: int, seed: int) -> RunFiles:
    return RunFiles(run_dir(root, fleet, seed))


def policy_path(fleet: int, seed: int, root: str | Path = MODELS) -> Path:
    """The train stage's ``policy.pt`` for (fleet, seed)."""
    return run_files(root, fleet, seed).policy


# ----------------------------------------------------------------- config.json
def write_config(path: Path, settings: dict) -> None:
    missing = [k for k in SETTINGS_KEYS if k not in settings]
    if missing:
        raise ValueError(f"training settings without {missing}")
    path.write_text(dumps_json(settings))


def read_config(path: Path) -> dict:
    settings = read_json(path)
    if not isinstance(settings, dict) or (missing := [k for k in SETTINGS_KEYS if k not in settings]):
        raise UserError(f"{path}: not a training run's settings (expected keys {', '.join(SETTINGS_KEYS)})")
    return settings


# ---------------------------------------------------------------- summary.json
def write_summary(path: Path, state: dict, baseline: dict, digest: str, finished: bool) -> dict:
    summary = {"state": {k: state[k] for k in STATE_KEYS}, "baseline": baseline, "digest": digest,
               "finished": finished}
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def read_summary(path: Path) -> dict | None:
    """A finished run's summary, or None where the run has none (not finished, or not trained here)."""
    if not path.exists():
        return None
    summary = read_json(path)
    if not isinstance(summary, dict) or not isinstance(summary.get("state"), dict) or \
            any(k not in summary["state"] for k in STATE_KEYS):
        raise UserError(f"{path}: not a training summary (expected 'state' with {', '.join(STATE_KEYS)})")
    return summary


# ------------------------------------------------------------------ the log
def read_curves(live_dir: Path) -> dict[str, tuple[list[int], list[float]]]:
    """DVCLive's curves of one run: {name: (steps, values)}; {} where the run logged none."""
    curves = {}
    plots = Path(live_dir) / "plots" / "metrics"
    for tsv in sorted(plots.glob("*.tsv")) if plots.is_dir() else []:
        steps, values = [], []
        with open(tsv, newline="") as f:
            reader = csv.DictReader(f, delimiter="\t")
            for k, row in enumerate(reader, start=2):
                try:
                    steps.append(int(row["step"]))
                    values.append(float(row[tsv.stem]))
                except (KeyError, TypeError, ValueError):
                    raise UserError(f"{tsv}: line {k}: expected a step and a number in columns 'step' and "
                                    f"'{tsv.stem}'") from None
        if values and not all(math.isfinite(v) for v in values):
            raise UserError(f"{tsv}: a value that is not a finite number")
        curves[tsv.stem] = (steps, values)
    return curves
