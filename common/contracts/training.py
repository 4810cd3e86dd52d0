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

Every file above reproduces byte for byte from the same inputs, so that ``dvc repro`` of the committed
baseline leaves ``git status`` clean. How long the iterations took on this machine is therefore kept
apart, in the work area: ``.../seed_<s>.clock-<digest>.tsv`` beside the work folder (:func:`clock_file`),
one row per iteration (:data:`CLOCK_COLUMNS`), appended as the run goes and cut back to its checkpoint
when it resumes. Written by the training loop (:class:`Clock`); read by it when it resumes and by
``sim.train`` for the table that ``dvc plots`` draws against wall time (:mod:`common.contracts.curves`).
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
STATE_KEYS = ("iteration", "best_cost", "best_iteration", "first_beat_iteration", "decisions")
#: The logged curves: per iteration, and (``val_*``) at each checkpoint.
CURVES = ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "episode_reward", "avg_wait_min",
          "evmt_miles", "rebalance_trips", "val_avg_wait_min", "val_evmt_miles", "val_cost", "val_beats_maxweight")
#: The wall-clock record's columns: the iteration (from 1), its seconds, and decisions per second in it.
CLOCK_COLUMNS = ("iteration", "wall_s", "decisions_per_s")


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


# ---------------------------------------------------------------- the clock
def clock_file(work: str | Path, digest: str) -> Path:
    """The wall-clock record of the run of settings ``digest`` whose work stem is ``work`` (a job's
    ``work``: :func:`work_stem`)."""
    stem = Path(work)
    return stem.with_name(f"{stem.name}.clock-{digest}.tsv")


def read_clock(path: Path) -> dict[int, tuple[float, float | None]]:
    """{iteration: (its wall seconds, decisions per second)} of a clock record; {} where there is none. A
    malformed record raises UserError naming the file and the line."""
    if not Path(path).is_file():
        return {}
    rows: dict[int, tuple[float, float | None]] = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f, delimiter="\t")
        if tuple(reader.fieldnames or ()) != CLOCK_COLUMNS:
            raise UserError(f"{path}: expected the columns {', '.join(CLOCK_COLUMNS)} (a training run's clock)")
        for k, row in enumerate(reader, start=2):
            try:
                it, wall = int(row["iteration"]), float(row["wall_s"])
                rate = float(row["decisions_per_s"]) if row["decisions_per_s"] else None
            except (TypeError, ValueError):
                raise UserError(f"{path}: line {k}: expected an iteration, its seconds and its decisions per "
                                "second") from None
            if it < 1 or not math.isfinite(wall) or wall < 0:
                raise UserError(f"{path}: line {k}: expected an iteration from 1 and a finite time")
            rows[it] = (wall, rate)
    return rows


def elapsed(clock: dict[int, tuple], iteration: int | None) -> float | None:
    """The wall seconds of iterations 1 to ``iteration``; None where the record lacks one of them."""
    if iteration is None or any(i not in clock for i in range(1, iteration + 1)):
        return None
    return sum(clock[i][0] for i in range(1, iteration + 1))


class Clock:
    """A run's wall-clock record as it trains: the rows of the iterations up to ``iteration`` (where the
    run starts, or resumes) are kept, later ones (redone now) dropped; a row is added per iteration."""

    def __init__(self, path: Path, iteration: int, log=print):
        self.path = Path(path)
        try:
            self.rows = {i: r for i, r in read_clock(self.path).items() if i <= iteration}
        except UserError as exc:  # a log, not an input of any output: the run goes on, its clock from here
            log(f"{exc}; starting the clock afresh")
            self.rows = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "w", newline="") as f:
            f.write("\t".join(CLOCK_COLUMNS) + "\n")
            for i in sorted(self.rows):
                f.write(self._line(i, *self.rows[i]))

    @staticmethod
    def _line(iteration: int, wall_s: float, rate: float | None) -> str:
        return f"{iteration}\t{wall_s!r}\t{'' if rate is None else repr(rate)}\n"

    def add(self, iteration: int, wall_s: float, decisions: int) -> float | None:
        """Record an iteration; its decisions per second."""
        rate = decisions / wall_s if wall_s > 0 else None
        self.rows[iteration] = (wall_s, rate)
        with open(self.path, "a") as f:
            f.write(self._line(iteration, wall_s, rate))
        return rate

    def elapsed(self, iteration: int | None) -> float | None:
        return elapsed(self.rows, iteration)
