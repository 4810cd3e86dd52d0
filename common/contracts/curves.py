"""The training runs' curves, every seed of every fleet in one long table each, for ``dvc plots``.

Written by the results report (:mod:`reports.report_results`) from the train stage's logs
(:mod:`common.contracts.training`); read by DVC (the top-level ``plots`` of ``dvc.yaml``, drawn with the
template ``.dvc/plots/seeds.json``: one chart per curve, a row per fleet, a line per seed).

``reports/curves/validation.tsv``: one row per (fleet, series, checkpoint): :data:`VALIDATION`, where
``series`` is ``seed <s>`` (the greedy policy on the validation episodes) or ``MaxWeight`` (its level on
the same episodes, as two rows at the first and last checkpoint, so that it draws a flat line under
both x axes).

``reports/curves/training_<curve>.tsv``, one per curve of :data:`TRAINING`: one row per (fleet, seed,
iteration): ``fleet``, ``series``, ``iteration``, ``<curve>`` (a file per curve, because DVC's page
embeds every column of a file in every chart drawn from it).

``iteration`` counts from 1 (DVCLive's step + 1). Numbers have 6 significant digits (enough to draw; the
runs' own logs keep every digit), and the same inputs give the same bytes; a value a run did not log is
empty.

:data:`CLOCK_TABLE`: the validation rows again, with ``elapsed_s``, the run's training wall time at that
iteration (:data:`CLOCK`), for the chart against wall time. Written by the train stage after its runs
(:func:`sim.train.write_clock_table`) from the runs' clock records, outside DVC and git: wall times
differ run to run, and everything DVC tracks reproduces byte for byte. A checkpoint whose run's clock
this machine has not recorded (a policy pulled, not trained here) has no row.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

OUT = Path("reports/curves")
VALIDATION_FILE = "validation.tsv"
VALIDATION = ("fleet", "series", "iteration", "val_avg_wait_min", "val_evmt_miles")
CLOCK = ("fleet", "series", "iteration", "elapsed_s", "val_avg_wait_min", "val_evmt_miles")
CLOCK_TABLE = Path("logs/train/validation_by_wall_time.tsv")
TRAINING = ("episode_reward", "avg_wait_min", "policy_loss", "value_loss", "approx_kl")
#: The MaxWeight level's columns in a training summary's ``baseline``, by the validation column.
BASELINE_KEYS = {"val_avg_wait_min": "avg_wait_min", "val_evmt_miles": "evmt_miles"}


def training_file(curve: str) -> str:
    return f"training_{curve}.tsv"


def _cell(v) -> str:
    return "" if v is None else f"{float(v):.6g}" if isinstance(v, float) else str(v)


def _table(columns: tuple[str, ...], rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, delimiter="\t", lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([_cell(row.get(c)) for c in columns])
    return buf.getvalue()


def _validation_rows(runs: dict[int, dict[int, dict]], baselines: dict[int, dict | None], clocked: bool) -> list[dict]:
    """One row per (fleet, seed, checkpoint), then each fleet's MaxWeight level at its first and last
    checkpoint; ``clocked``: only the checkpoints with a wall time (``elapsed_s`` curve), which x then is."""
    rows: list[dict] = []
    for fleet, seeds in runs.items():
        xs = []
        for seed, curves in seeds.items():
            clock = dict(zip(*curves.get("elapsed_s", ([], []))))
            val_steps = curves.get("val_avg_wait_min", ([], []))[0]
            for k, step in enumerate(val_steps):
                if clocked and step not in clock:
                    continue
                row = {"fleet": fleet, "series": f"seed {seed}", "iteration": step + 1, "elapsed_s": clock.get(step)}
                for col in BASELINE_KEYS:
                    if col in curves and k < len(curves[col][1]) and curves[col][0][k] == step:
                        row[col] = curves[col][1][k]
                rows.append(row)
                xs.append((row["iteration"], row["elapsed_s"]))
        base = baselines.get(fleet)
        if base and xs:
            level = {col: base.get(key) for col, key in BASELINE_KEYS.items()}
            for x in (min(xs, key=lambda t: t[clocked] or 0), max(xs, key=lambda t: t[clocked] or 0)):
                rows.append({"fleet": fleet, "series": "MaxWeight", "iteration": x[0], "elapsed_s": x[1], **level})
    return rows


def tables(runs: dict[int, dict[int, dict]], baselines: dict[int, dict | None]) -> dict[str, str]:
    """{file name: text} of every table of ``runs`` (fleet -> seed -> {curve: (steps, values)}, as
    :func:`common.contracts.training.read_curves` gives them) and each fleet's MaxWeight level on the
    validation episodes (``baselines``: fleet -> a summary's ``baseline``, or None)."""
    train_rows: dict[str, list[dict]] = {c: [] for c in TRAINING}
    for fleet, seeds in runs.items():
        for seed, curves in seeds.items():
            for c in TRAINING:
                for step, v in zip(*curves.get(c, ([], []))):
                    train_rows[c].append({"fleet": fleet, "series": f"seed {seed}", "iteration": step + 1, c: v})
    out = {VALIDATION_FILE: _table(VALIDATION, _validation_rows(runs, baselines, clocked=False))}
    for c in TRAINING:
        out[training_file(c)] = _table(("fleet", "series", "iteration", c), train_rows[c])
    return out


def clock_table(runs: dict[int, dict[int, dict]], baselines: dict[int, dict | None]) -> str:
    """The text of :data:`CLOCK_TABLE`: ``runs`` as for :func:`tables`, each with its ``elapsed_s`` curve
    (step -> the run's wall seconds at that step)."""
    return _table(CLOCK, _validation_rows(runs, baselines, clocked=True))


def write(folder: Path, tables_: dict[str, str]) -> None:
    """Write the tables into ``folder`` (the report stage's temporary ``reports/curves``)."""
    for name, text in tables_.items():
        (Path(folder) / name).write_text(text)
