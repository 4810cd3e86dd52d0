"""The evaluation's artefacts (``results/evaluate``) and the one table of metrics behind them.

Written by the ``evaluate`` stage (:mod:`sim.evaluation`), read by the results report (and the sweep's
metrics use the same blocks). :data:`METRICS` says, per metric, where it comes from, how it is shown
and which column of the paper's Tables 1-2 it stands beside; the aggregation, the CSV and Markdown
tables, ``summary.json`` and the report all iterate over it, so a new metric is one row here (and its
value in :meth:`sim.episode.EpisodeResult.scalars`).

Files (:data:`NAMES`), replaced together as one set:

* ``metrics.json``: ``{"fleets": {"<m>": {"<policy>": <block>}}, "settings": {...}, "other_network":
  {scenario, distance, fluid_bound, fleets: {...benchmarks only}} | null, "policies": {name: {color,
  learned}}}``, and with ``eval.arrivals: replay`` a ``replay`` block. A block holds the mean over
  test episodes of every metric of :data:`METRICS` that applies (:func:`keys`), ``episodes``, ``ci95``
  ({metric: [lo, hi] | null}, the t-interval across episodes), ``solver`` (a policy's counters, if
  any), ``paper_episode`` (the paper's own test episode: :func:`paper_episode_keys`) and, with time
  bins, ``by_bin``. A learned policy's block is pooled over its training seeds (ci95: the two-way
  bootstrap over seeds and episodes) and adds ``seeds`` (one block per seed, with ``seed``) and
  ``across_seeds`` (:mod:`sim.evaluation.across_seeds`; its ``vs_policies`` pairs it with every benchmark). ``settings`` holds the run's settings, among them
  ``fluid_bound`` (the demand's fluid bound, :mod:`sim.fluid`) and the model's ``distance``.
* ``summary.json``: the DVC metric, per fleet and policy the :attr:`Metric.summary` metrics.
* ``episodes.csv``: one row per fleet, policy, training seed (empty for a benchmark) and episode, the
  :attr:`Metric.per_episode` metrics.
* ``sample_paths.npz``: p_i and v_i at every decision of test episode 0, per fleet and policy (a learned
  policy's first seed): ``p/<m>/<policy>``, ``v/<m>/<policy>``, ``decision_t``, ``zone_ids``.
* ``tables/fleet_<m>.csv`` and ``.md``: our figures beside the paper's Tables 1-2 (:data:`TABLE`).
"""

from __future__ import annotations

import csv
import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.errors import UserError
from common.io import dumps_json, read_json
from common.outputs import check_complete

OUT_DIR = Path("results/evaluate")
NAMES = ("metrics.json", "summary.json", "episodes.csv", "sample_paths.npz", "tables")
BASELINE = "MaxWeight"  # the policy the relative columns divide by, as the paper's tables do


@dataclass(frozen=True)
class Metric:
    name: str  # its key in every block and column of episodes.csv
    label: str  # its header in the tables and the report
    digits: int  # decimals shown
    relative: bool = False  # a ratio to the baseline on the same episode (then averaged), not a scalar of its own
    paper: str | None = None  # the column of paper/results_fleet_<m>.csv it stands beside
    paper_episode: bool = False  # also given for the paper's own test episode
    summary: bool = False  # in summary.json (what `dvc exp show` lists)
    patience: bool = False  # only with impatient passengers (sim.patience_s)

    @property
    def per_episode(self) -> bool:
        return not self.relative


METRICS: tuple[Metric, ...] = (
    Metric("avg_wait_min", "avg wait (min)", 2, paper="avg_wait_min", paper_episode=True, summary=True),
    Metric("total_wait_min", "total wait (min)", 0, paper_episode=True),
    Metric("rebalance_trips", "rebalance trips", 0, paper="rebalance_trips", paper_episode=True),
    Metric("evmt_miles", "EVMT (mi)", 0, paper_episode=True, summary=True),
    Metric("avg_evmt_per_trip", "avg EVMT / trip (mi)", 2, paper="avg_evmt", paper_episode=True),
    Metric("rel_cost_wait", "rel. cost of wait", 2, relative=True, paper="rel_cost_wait", paper_episode=True),
    Metric("rel_evmt", "rel. EVMT", 2, relative=True, paper="rel_evmt", paper_episode=True),
    Metric("arrivals", "arrivals", 0, paper_episode=True),
    Metric("served", "served", 0),
    Metric("waiting_at_end", "waiting at end", 0),
    Metric("occupied_miles", "occupied miles", 0),
    Metric("avg_wait_served_min", "avg wait of the served (min)", 2),
    Metric("abandoned", "left unserved", 0, paper_episode=True, patience=True),
    Metric("abandon_rate", "abandon rate", 4, paper_episode=True, patience=True),
)
BY_NAME = {m.name: m for m in METRICS}
#: The columns of the tables beside the paper's: the metrics the paper's Tables 1-2 have.
TABLE: tuple[Metric, ...] = tuple(m for m in METRICS if m.paper)


def keys(patience: bool, where: str = "block") -> tuple[str, ...]:
    """The metrics a block (``where``: block | episode | summary | paper_episode) holds."""
    test = {"block": lambda m: True, "episode": lambda m: m.per_episode, "summary": lambda m: m.summary,
            "paper_episode": lambda m: m.paper_episode}[where]
    return tuple(m.name for m in METRICS if test(m) and (patience or not m.patience))


def paper_episode_keys(patience: bool) -> tuple[str, ...]:
    return keys(patience, "paper_episode")


def paths(out: Path = OUT_DIR) -> list[Path]:
    return [Path(out) / n for n in NAMES]


# ------------------------------------------------------------------- writing
def summary(met: dict) -> dict:
    """The headline numbers per fleet and policy: what ``dvc exp show`` lists for each experiment."""
    keys_ = [m.name for m in METRICS if m.summary]
    return {f: {name: {k: b[k] for k in keys_} for name, b in fm.items()} for f, fm in met["fleets"].items()}


def episodes_csv(rows: list[tuple], patience: bool) -> str:
    """``rows``: (fleet, policy, seed or None, episode, scalars) per episode."""
    columns = keys(patience, "episode")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["fleet", "policy", "seed", "episode", *columns])
    for fleet, policy, seed, episode, s in rows:
        values = (repr(float(s[k])) if isinstance(s[k], float) else s[k] for k in columns)
        w.writerow([fleet, policy, "" if seed is None else seed, episode, *values])
    return buf.getvalue()


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Like numpy.savez, but with fixed timestamps and order so the bytes are reproducible."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            zf.writestr(info, buf.getvalue())


def _fmt(digits: int, x) -> str:
    return "" if x is None or x == "" else f"{float(x):.{digits}f}"


def table_csv(fleet_metrics: dict, paper: dict[str, dict], alpha: float) -> str:
    """Our figures beside the paper's (``paper``: its rows by algorithm, PPO at ``alpha``)."""
    header = ["algorithm"]
    for m in TABLE:
        header += [m.name, f"{m.name}_paper_episode", f"{m.name}_paper"]
    header += ["total_wait_min", "evmt_miles", "paper_episode_arrivals"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for name in list(fleet_metrics) + [a for a in paper if a not in fleet_metrics]:
        b, p = fleet_metrics.get(name, {}), paper.get(name, {})
        pe = b.get("paper_episode") or {}
        row = [name if name != "PPO" else f"PPO (alpha={alpha:g})"]
        for m in TABLE:
            row += [_fmt(m.digits, b.get(m.name)), _fmt(m.digits, pe.get(m.name)), _fmt(m.digits, p.get(m.paper))]
        row += [_fmt(1, b.get("total_wait_min")), _fmt(1, b.get("evmt_miles")), _fmt(0, pe.get("arrivals"))]
        w.writerow(row)
    return buf.getvalue()


def table_markdown(fleet_metrics: dict, paper: dict[str, dict], fleet: int, alpha: float, episodes: int) -> str:
    head = "| algorithm | " + " | ".join(
        f"{m.label} (ours) | {m.label} (ours, paper's episode) | {m.label} (paper)" for m in TABLE) + " |"
    lines = [
        f"# Fleet {fleet}: our evaluation beside the paper's table",
        "",
        (f"Ours: mean over {episodes} Poisson test episode(s), +- the 95% half-interval across episodes; "
         "and the paper's own test episode (seed 0, the authors' draws). Relative columns against "
         "MaxWeight on the same passengers."),
        "",
        head,
        "|" + "---|" * (1 + 3 * len(TABLE)),
    ]
    for name in list(fleet_metrics) + [a for a in paper if a not in fleet_metrics]:
        b, p = fleet_metrics.get(name, {}), paper.get(name, {})
        pe = b.get("paper_episode") or {}
        cells = [name if name != "PPO" else f"PPO (alpha={alpha:g})"]
        for m in TABLE:
            val = _fmt(m.digits, b.get(m.name))
            ci = (b.get("ci95") or {}).get(m.name)
            if val and ci:
                val += " +- " + _fmt(m.digits, (ci[1] - ci[0]) / 2)
            cells += [val, _fmt(m.digits, pe.get(m.name)), _fmt(m.digits, p.get(m.paper))]
        lines.append("| " + " | ".join(cells) + " |")
    if paper:
        lines += ["", f"Paper: `paper/results_fleet_{fleet}.csv` (one 10-hour episode, seed 0)."]
    return "\n".join(lines) + "\n"


def write(tmp: list[Path], met: dict, episode_rows: list[tuple], patience: bool, arrays: dict[str, np.ndarray],
          paper_tables: dict[str, dict], alpha: float) -> None:
    """Write the whole set into ``tmp`` (temporaries of :func:`paths`, in :data:`NAMES` order);
    ``paper_tables``: per fleet key the paper's rows by algorithm (:func:`common.paper.table`)."""
    metrics_json, summary_json, episodes, npz, tables = tmp
    metrics_json.write_text(dumps_json(met))
    summary_json.write_text(dumps_json(summary(met)))
    episodes.write_text(episodes_csv(episode_rows, patience))
    write_npz(npz, arrays)
    tables.mkdir()
    for f, fleet_metrics in met["fleets"].items():
        paper = paper_tables.get(f, {})
        (tables / f"fleet_{f}.csv").write_text(table_csv(fleet_metrics, paper, alpha))
        (tables / f"fleet_{f}.md").write_text(table_markdown(fleet_metrics, paper, int(f), alpha,
                                                             met["settings"]["episodes"]))


# ------------------------------------------------------------------- reading
@dataclass(frozen=True)
class Evaluation:
    """The evaluation's outputs as the report reads them."""

    metrics: dict
    episodes: list[dict]
    paths: dict[str, np.ndarray]


def read(out: Path = OUT_DIR) -> Evaluation:
    """The evaluation's outputs; a missing or malformed file is one line naming it."""
    met_path, _, episodes_path, npz_path, _ = paths(out)
    check_complete(*paths(out))
    if not met_path.exists():
        raise UserError(f"{met_path}: not found (run the evaluate stage first)")
    met = read_json(met_path)
    if not isinstance(met, dict) or not isinstance(met.get("fleets"), dict) or "settings" not in met:
        raise UserError(f"{met_path}: not the evaluation's metrics (expected 'fleets' and 'settings')")
    try:
        with open(episodes_path, newline="") as f:
            episodes = list(csv.DictReader(f))
    except FileNotFoundError:
        raise UserError(f"{episodes_path}: not found (run the evaluate stage first)") from None
    try:
        with np.load(npz_path, allow_pickle=False) as npz:
            arrays = dict(npz)
    except FileNotFoundError:
        raise UserError(f"{npz_path}: not found (run the evaluate stage first)") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise UserError(f"{npz_path}: not a readable set of sample paths ({exc})") from None
    return Evaluation(met, episodes, arrays)
