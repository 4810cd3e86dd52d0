"""The ``evaluate`` stage: every policy on the same test episodes, for every fleet size.

    python -m sim.evaluate [--params params.yaml] [--model-dir data/model]
                           [--out results/evaluate] [--fleets 1000 600] [--episodes 10]
                           [--seed 0] [--policies MaxWeight None ...] [--models-dir models]

Episode e (e = 0 .. eval.episodes - 1) uses the passengers of seed
(eval.seed, e) (see :mod:`sim.arrivals`); they are drawn once and shared by
every policy and fleet (common random numbers). Besides these Poisson test
episodes, every policy also runs the paper's own test episode
(:func:`sim.arrivals.paper_episode`: the authors' Bernoulli draws with seed 0,
46,377 arrivals on the paper's demand), reported apart as ``paper_episode``.
Outputs, in ``--out``:

* ``metrics.json``: ``{"fleets": {"<m>": {"<policy>": {avg_wait_min,
  total_wait_min, rebalance_trips, evmt_miles, avg_evmt_per_trip,
  rel_cost_wait, rel_evmt, arrivals, served, waiting_at_end, occupied_miles,
  avg_wait_served_min, episodes, ci95: {metric: [lo, hi]}, [solver: {...}],
  paper_episode: {arrivals, avg_wait_min, total_wait_min, rebalance_trips,
  evmt_miles, avg_evmt_per_trip, rel_cost_wait, rel_evmt}}}},
  a learned policy (PPO) also ``seeds`` (one such block per training seed,
  with its ``seed``) and ``across_seeds`` (:func:`sim.seeds.across_seeds`);
  its own values are then pooled over seeds and episodes, ci95 the two-way
  bootstrap interval over both, paper_episode the mean over seeds;
  "settings": {...}, "other_network": {scenario, distance, fleets: {...as above,
  benchmarks only}} or null}``. ``other_network`` is the same demand on the
  other distance reading (``--alt-model-dir``); ``backpressure_readings`` every
  reading of BackPressure on the paper's episode (with BackPressure in the
  policy list). Values are means over episodes. avg_wait_min is the
  total wait of all arrivals (served passengers: arrival to matching; those
  still waiting at the horizon: arrival to T) divided by the arrivals, as in
  the paper (cost of waiting = average wait x passengers). rel_cost_wait and
  rel_evmt are per-episode ratios to MaxWeight on the same passengers, then
  averaged (null without MaxWeight, or when MaxWeight has no EVMT).
  ci95 is the t-interval of the mean across episodes (null for one episode).
  With time bins (a demand model of several, :mod:`sim.scenario`) every block of the
  Poisson episodes also has ``by_bin``: per bin of arrival, for the bins the horizon
  reaches, the mean ``arrivals`` and ``avg_wait_min`` (the mean over episodes of the
  average wait of the passengers who arrived in that bin); and ``settings`` has
  ``bins`` and ``fluid_bound`` (:func:`sim.fluid.binned_summary`: the peak bin's
  bound ``min_fleet``, which bin, every bin's bound and the mean rate's).
  With ``sim.patience_s`` (impatient passengers, :mod:`sim.core`) every block,
  paper_episode included, also has ``abandoned`` (riders who left unserved) and
  ``abandon_rate`` (abandoned / arrivals), with their ci95, and ``settings`` the
  ``patience_s``; without it none of them is written.
* ``summary.json``: average wait and EVMT per fleet and policy (the DVC metric
  that ``dvc exp show`` lists).
* ``tables/fleet_<m>.csv`` and ``tables/fleet_<m>.md``: our numbers beside the
  paper's Tables 1/2 (``paper/results_fleet_<m>.csv``; PPO at the
  top-level alpha). A directory, so that the stage's outputs do not depend on
  ``eval.fleets``.
* ``episodes.csv``: one row per fleet, policy, training seed (empty for the
  benchmarks) and episode.
* ``sample_paths.npz``: p_i and v_i at every decision of episode 0, per fleet
  and policy (a learned policy's first training seed; keys ``p/<m>/<policy>``, ``v/<m>/<policy>``, ``decision_t``,
  ``zone_ids``), written with fixed zip timestamps so the bytes are deterministic.

All files are written atomically; wall times go to stdout only, so the same
inputs give the same bytes.

The (fleet, policy, seed) runs are Ray tasks, ``ray.workers`` at a time
(:mod:`sim.fanout`); the outputs do not depend on how they are spread.

Policies are looked up by name in :data:`sim.policies.registry.POLICIES` (an unknown
name is an error); learned ones (PPO) read their weights under ``--models-dir``.
Any other policy object can be passed to :func:`evaluate` through ``factories``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import sys
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import config as params_mod
from common import demand_model
from common.errors import run_main
from common.io import atomic_outputs, dumps_json, metric, prepare_outputs
from common.paths import MODEL_DIR, MODELS_DIR, PAPER_DIR
from sim import fleets as fleets_mod
from sim.arrivals import episode_seed_sequence, paper_episode, sample_episode
from sim.core import EpisodeResult
from sim.policies import Policy, PolicyConfig
from sim.policies.registry import BENCHMARKS, POLICIES, check_names, make_policy
from sim.runner import run_episodes
from sim.scenario import Scenario, load_model_dir

OUT_DIR = Path("results/evaluate")
BASELINE = "MaxWeight"
MAX_BATCH = 64  # episodes per core batch (memory: the vehicle ring is R x n per episode)

METRICS = (
    "avg_wait_min", "total_wait_min", "rebalance_trips", "evmt_miles", "avg_evmt_per_trip", "rel_cost_wait",
    "rel_evmt", "arrivals", "served", "waiting_at_end", "occupied_miles", "avg_wait_served_min",
)
EPISODE_COLUMNS = (
    "arrivals", "served", "waiting_at_end", "avg_wait_min", "total_wait_min", "rebalance_trips", "evmt_miles",
    "avg_evmt_per_trip", "occupied_miles", "avg_wait_served_min",
)
# With sim.patience_s only (then EpisodeResult.scalars() has them): the riders who left unserved and
# their share of the arrivals. Without patience every output keeps its keys and bytes.
PATIENCE_KEYS = ("abandoned", "abandon_rate")


def _with_patience(keys: tuple[str, ...], results: list[EpisodeResult]) -> tuple[str, ...]:
    """``keys``, and the abandonment metrics where the episodes had patience."""
    return keys + PATIENCE_KEYS if results and results[0].patience else keys

PolicyFactory = Callable[[Scenario], Policy]


@dataclass
class Run:
    """The episodes of one policy at one fleet size."""

    fleet: int
    policy: str
    results: list[EpisodeResult]  # the Poisson test episodes
    diagnostics: dict
    wall_s: float
    decisions: int
    paper: EpisodeResult | None = None  # the paper's own test episode
    seed: int | None = None  # the training seed of a learned policy (one Run per seed)


# ------------------------------------------------------------------- running
def policy_factories(names: list[str], config: PolicyConfig,
                     seeds: list[int] | None = None) -> dict[str, PolicyFactory | dict[int, PolicyFactory]]:
    """Factories for the named policies (a UserError for an unknown name); a learned policy gets
    one factory per training seed in ``seeds`` (``{seed: factory}``)."""
    out: dict = {}
    for name in check_names(names):
        if POLICIES[name].learned and seeds:
            out[name] = {s: _seeded_factory(name, dataclasses.replace(config, seed=s)) for s in seeds}
        else:
            out[name] = lambda sc, _n=name: make_policy(_n, sc, config)
    return out


def _seeded_factory(name: str, config: PolicyConfig) -> PolicyFactory:
    return lambda sc: make_policy(name, sc, config)


@dataclass(frozen=True)
class _Task:
    fleet: int
    policy: str
    seed: int | None
    factory: PolicyFactory


def _run_task(task: _Task, shared: tuple) -> Run:
    """One policy at one fleet on every test episode (a Ray task, or a call in this process)."""
    scenario, arrivals, horizon_s, interval_s, due_intervals, clip, with_paper = shared
    sc = scenario.with_fleet(task.fleet)
    policy = task.factory(sc)
    policy.reset()
    t0 = time.perf_counter()
    results: list[EpisodeResult] = []
    for lo in range(0, len(arrivals), MAX_BATCH):
        results += run_episodes(sc, policy, arrivals[lo : lo + MAX_BATCH], horizon_s, interval_s,
                                due_intervals=due_intervals, clip=clip)
    wall = time.perf_counter() - t0
    decisions = sum(r.decisions for r in results)
    paper = results.pop() if with_paper else None
    return Run(task.fleet, task.policy, results, policy.diagnostics(), wall, decisions, paper, task.seed)


def evaluate(
    scenario: Scenario, fleets: list[int], factories: dict, episodes: int, seed: int,
    horizon_s: int, interval_s: int, due_intervals: int = 3, clip: bool = False, log=print,
    patience_s: float | None = None,
    workers: int = 1, address: str | None = None, arrivals: list | None = None,
) -> list[Run]:
    """Run every policy at every fleet size on the same ``episodes`` test episodes, then the paper's.

    ``factories`` maps a name to a factory, or to ``{training seed: factory}`` for a learned policy
    (one Run per seed). The (fleet, policy, seed) runs are Ray tasks, ``workers`` at a time
    (:mod:`sim.fanout`); results do not depend on how they are spread. Given ``arrivals`` (the
    recorded trips replayed, :mod:`sim.replay`), those are the episodes, and there is no paper's
    episode (``Run.paper`` is None).
    """
    from sim import fanout

    replayed = arrivals is not None
    scenario.check_horizon(horizon_s)
    if not replayed:
        arrivals = [sample_episode(scenario, horizon_s, episode_seed_sequence(seed, e), patience_s)
                    for e in range(episodes)]
        arrivals.append(paper_episode(scenario, horizon_s, patience_s=patience_s))  # the last of the batch
    episodes = len(arrivals) - (0 if replayed else 1)
    tasks = []
    for fleet in fleets:
        for name, factory in factories.items():
            variants = factory.items() if isinstance(factory, dict) else [(None, factory)]
            tasks += [_Task(fleet, name, s, f) for s, f in variants]
    shared = (scenario, arrivals, horizon_s, interval_s, due_intervals, clip, not replayed)
    runs = fanout.run(_run_task, tasks, workers=workers, address=address, shared=shared)
    for run in runs:
        results = run.results
        label = run.policy if run.seed is None else f"{run.policy}[{run.seed}]"
        log(f"fleet {run.fleet:>5} {label:<13} {episodes} episodes in {run.wall_s:7.3f} s "
            f"({1e6 * run.wall_s / max(run.decisions, 1):8.1f} us/decision incl. simulation); "
            f"avg wait {np.mean([r.avg_wait_min for r in results]):8.3f} min, "
            f"EVMT {np.mean([r.evmt_miles for r in results]):9.1f} mi")
    return runs


def backpressure_readings(scenario: Scenario, fleets: list[int], config: PolicyConfig, horizon_s: int,
                          interval_s: int) -> list[dict]:
    """Every reading of BackPressure (:data:`sim.policies.backpressure.READINGS`) on the paper's own episode."""
    from sim.policies.backpressure import READINGS, BackPressure

    arrivals = [paper_episode(scenario, horizon_s)]
    out = []
    for reading in READINGS:
        settings = {k: v for k, v in reading.items() if k != "label"}
        cfg = dataclasses.replace(config, **settings)
        fleets_out = {}
        for fleet in fleets:
            sc = scenario.with_fleet(fleet)
            (res,) = run_episodes(sc, BackPressure(sc, cfg), arrivals, horizon_s, interval_s)
            fleets_out[str(fleet)] = {"avg_wait_min": metric(res.avg_wait_min), "rebalance_trips": res.rebalance_trips,
                                      "avg_evmt_per_trip": metric(res.avg_evmt_per_trip)}
        out.append({**reading, "fleets": fleets_out})
    return out


# -------------------------------------------------------------------- replay
def replay_block(replay_runs: list[Run], info: dict, data_source: str | None) -> dict:
    """``metrics.json["replay"]``: every policy on the recorded trips (the rankings beside the Poisson
    episodes' are added by :func:`write_outputs`, which has those metrics).

    ``data_source`` is the model's ``data.source``: the sample city's recorded trips are synthetic.
    """
    return {
        "data_source": data_source,
        "synthetic": data_source == "sample",
        **{k: info[k] for k in ("days", "trips_per_day", "window_s", "windows_per_episode", "days_repeat", "trips",
                                "trip_time")},
        **({"trip_time_s": info["trip_time_s"]} if "trip_time_s" in info else {}),
        "episodes": len(info["episodes"]),
        "episode_days": [e["days"] for e in info["episodes"]],
        "fleets": metrics(replay_runs, {})["fleets"],
    }


# --------------------------------------------------------------- aggregation
def _ci95(x: np.ndarray) -> list[float] | None:
    if len(x) < 2 or not np.isfinite(x).all():
        return None
    from scipy.stats import t as student_t

    half = float(student_t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    m = float(x.mean())
    return [metric(m - half), metric(m + half)]


def _per_episode(run: Run, base: Run | None) -> dict[str, np.ndarray]:
    cols = {k: np.array([r.scalars()[k] for r in run.results], dtype=float)
            for k in _with_patience(EPISODE_COLUMNS, run.results)}
    if base is None:
        nan = np.full(len(run.results), np.nan)
        cols["rel_cost_wait"], cols["rel_evmt"] = nan, nan.copy()
    else:
        bw = np.array([r.total_wait_s for r in base.results], dtype=float)
        be = np.array([r.evmt_miles for r in base.results], dtype=float)
        w = np.array([r.total_wait_s for r in run.results], dtype=float)
        e = np.array([r.evmt_miles for r in run.results], dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            cols["rel_cost_wait"] = np.where(bw > 0, w / bw, np.nan)
            cols["rel_evmt"] = np.where(be > 0, e / be, np.nan)
    return cols


PAPER_EPISODE_KEYS = ("arrivals", "avg_wait_min", "total_wait_min", "rebalance_trips", "evmt_miles",
                      "avg_evmt_per_trip")


def _paper_episode(res: EpisodeResult, base: EpisodeResult | None) -> dict:
    """The paper's own test episode, with the paper's relative columns against MaxWeight on it."""
    s = res.scalars()
    out = {k: (metric(float(s[k])) if isinstance(s[k], float) else s[k])
           for k in _with_patience(PAPER_EPISODE_KEYS, [res])}
    out["rel_cost_wait"] = metric(res.total_wait_s / base.total_wait_s) if base and base.total_wait_s > 0 else None
    out["rel_evmt"] = metric(res.evmt_miles / base.evmt_miles) if base and base.evmt_miles > 0 else None
    return out


def _means(cols: dict[str, np.ndarray], keys) -> dict:
    """The mean of each column (over episodes, or seeds x episodes); None where a value is not finite."""
    return {key: metric(float(cols[key].mean())) if np.isfinite(cols[key]).all() else None for key in keys}


def by_bin(results: list[EpisodeResult]) -> dict | None:
    """With time bins, per bin of arrival (the bins the horizon reaches): the mean arrivals and the mean
    over episodes of the average wait of those passengers; None with one bin."""
    if not results or results[0].arrivals_by_bin is None:
        return None
    arrivals = np.mean([r.arrivals_by_bin for r in results], axis=0)
    wait = np.mean([r.avg_wait_by_bin_min for r in results], axis=0)
    return {"arrivals": [metric(float(x)) for x in arrivals], "avg_wait_min": [metric(float(x)) for x in wait]}


def _run_metrics(run: Run, base: Run | None) -> tuple[dict, dict[str, np.ndarray]]:
    """The usual metric block of one run (means, ci95, solver, paper_episode, by_bin) and its per-episode columns."""
    cols = _per_episode(run, base)
    keys = _with_patience(METRICS, run.results)
    m: dict = _means(cols, keys)
    m["episodes"] = len(run.results)
    m["ci95"] = {key: _ci95(cols[key]) for key in keys}
    if (bins := by_bin(run.results)) is not None:  # time bins only: one-bin outputs keep their bytes
        m["by_bin"] = bins
    if run.diagnostics:
        m["solver"] = run.diagnostics
    if run.paper is not None:
        m["paper_episode"] = _paper_episode(run.paper, base.paper if base else None)
    return m, cols


def _seeded_metrics(runs: list[Run], base: Run | None, base_cols: dict | None) -> dict:
    """A learned policy trained on several seeds: the pooled block, ``seeds`` and ``across_seeds``.

    The pooled values are means over seeds and episodes, their ci95 the two-way bootstrap interval
    over seeds and episodes (:mod:`sim.seeds`); ``paper_episode`` is the mean over seeds.
    """
    from sim.seeds import across_seeds, ci_seeds_episodes

    per_seed = [(run.seed, *_run_metrics(run, base)) for run in runs]
    keys = _with_patience(METRICS, runs[0].results)
    stacked = {key: np.stack([cols[key] for _, _, cols in per_seed]) for key in keys}
    seeds = [{"seed": seed, **pm} for seed, pm, _ in per_seed]
    if len(runs) == 1:  # one seed: its own block (t-intervals across episodes), and the same lists
        return {**per_seed[0][1], "seeds": seeds,
                "across_seeds": across_seeds(stacked, base_cols, [runs[0].seed])}
    m: dict = _means(stacked, keys)
    m["episodes"] = len(runs[0].results)
    m["ci95"] = {key: (ci_seeds_episodes(stacked[key]) if np.isfinite(stacked[key]).all() else None)
                 for key in keys}
    if (bins := by_bin([r for run in runs for r in run.results])) is not None:  # pooled over seeds and episodes
        m["by_bin"] = bins
    papers = [pm["paper_episode"] for _, pm, _ in per_seed if "paper_episode" in pm]
    if len(papers) == len(per_seed) and papers:
        m["paper_episode"] = {k: (None if any(p[k] is None for p in papers) else metric(np.mean([p[k] for p in papers])))
                              for k in papers[0]}
    m["seeds"] = seeds
    m["across_seeds"] = across_seeds(stacked, base_cols, [seed for seed, _, _ in per_seed])
    return m


def metrics(runs: list[Run], settings: dict) -> dict:
    out: dict = {"fleets": {}}
    for fleet in dict.fromkeys(r.fleet for r in runs):
        group = [r for r in runs if r.fleet == fleet]
        base = next((r for r in group if r.policy == BASELINE and r.seed is None), None)
        base_cols = _per_episode(base, base) if base is not None else None
        entry = {}
        for name in dict.fromkeys(r.policy for r in group):
            of_name = [r for r in group if r.policy == name]
            if of_name[0].seed is None:
                entry[name] = _run_metrics(of_name[0], base)[0]
            else:
                entry[name] = _seeded_metrics(of_name, base, base_cols)
        out["fleets"][str(fleet)] = entry
    out["settings"] = settings
    return out


def bins_settings(scenario: Scenario, horizon_s: int) -> dict:
    """With time bins, ``settings``' ``bins`` and ``fluid_bound`` (the peak bin's and each bin's,
    :func:`sim.fluid.binned_summary`); {} with one bin, so that its outputs keep their bytes."""
    if scenario.n_bins == 1:
        return {}
    from sim.fluid import binned_summary

    return {"bins": [{"start": demand_model.clock(a), "end": demand_model.clock(b)} for a, b in scenario.bins],
            "fluid_bound": binned_summary(scenario, horizon_s)}


# ------------------------------------------------------------------- outputs
def paper_table(fleet: int, alpha: float) -> dict[str, dict[str, str]]:
    """The paper's rows for this fleet (PPO at ``alpha``), keyed by algorithm; {} if none."""
    path = PAPER_DIR / f"results_fleet_{fleet}.csv"
    if not path.exists():
        return {}
    rows = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row["algorithm"] == "PPO":
                if row["alpha"] and math.isclose(float(row["alpha"]), alpha):
                    rows["PPO"] = row
            else:
                rows[row["algorithm"]] = row
    return rows


TABLE_COLUMNS = (  # (our metric, paper column, header, format)
    ("avg_wait_min", "avg_wait_min", "avg wait (min)", "{:.2f}"),
    ("rebalance_trips", "rebalance_trips", "rebalance trips", "{:.0f}"),
    ("avg_evmt_per_trip", "avg_evmt", "avg EVMT/trip (mi)", "{:.2f}"),
    ("rel_cost_wait", "rel_cost_wait", "rel. cost of wait", "{:.2f}"),
    ("rel_evmt", "rel_evmt", "rel. EVMT", "{:.2f}"),
)


def _fmt(fmt: str, x) -> str:
    return "" if x is None or x == "" else fmt.format(float(x))


def table_rows(fleet_metrics: dict, fleet: int, alpha: float) -> tuple[list[str], list[list[str]]]:
    paper = paper_table(fleet, alpha)
    header = ["algorithm"]
    for ours, _, _, _ in TABLE_COLUMNS:
        header += [ours, f"{ours}_paper_episode", f"{ours}_paper"]
    header += ["total_wait_min", "evmt_miles", "paper_episode_arrivals"]
    names = list(fleet_metrics) + [a for a in paper if a not in fleet_metrics]
    rows = []
    for name in names:
        m, p = fleet_metrics.get(name, {}), paper.get(name, {})
        pe = m.get("paper_episode") or {}
        row = [name if name != "PPO" else f"PPO (alpha={alpha:g})"]
        for ours, theirs, _, fmt in TABLE_COLUMNS:
            row += [_fmt(fmt, m.get(ours)), _fmt(fmt, pe.get(ours)), _fmt(fmt, p.get(theirs))]
        row += [_fmt("{:.1f}", m.get("total_wait_min")), _fmt("{:.1f}", m.get("evmt_miles")),
                _fmt("{:.0f}", pe.get("arrivals"))]
        rows.append(row)
    return header, rows


def table_csv(header: list[str], rows: list[list[str]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def table_markdown(fleet_metrics: dict, fleet: int, alpha: float, episodes: int) -> str:
    paper = paper_table(fleet, alpha)
    names = list(fleet_metrics) + [a for a in paper if a not in fleet_metrics]
    head = "| algorithm | " + " | ".join(
        f"{h} (ours) | {h} (ours, paper's episode) | {h} (paper)" for _, _, h, _ in TABLE_COLUMNS) + " |"
    lines = [
        f"# Fleet {fleet}: our evaluation beside the paper's table",
        "",
        (f"Ours: mean over {episodes} Poisson test episode(s), +- the 95% half-interval across episodes; "
         "and the paper's own test episode (seed 0, the authors' draws). Relative columns against "
         "MaxWeight on the same passengers."),
        "",
        head,
        "|" + "---|" * (1 + 3 * len(TABLE_COLUMNS)),
    ]
    for name in names:
        m, p = fleet_metrics.get(name, {}), paper.get(name, {})
        pe = m.get("paper_episode") or {}
        cells = [name if name != "PPO" else f"PPO (alpha={alpha:g})"]
        for ours, theirs, _, fmt in TABLE_COLUMNS:
            val = _fmt(fmt, m.get(ours))
            ci = (m.get("ci95") or {}).get(ours)
            if val and ci:
                val += " +- " + fmt.format((ci[1] - ci[0]) / 2)
            cells += [val, _fmt(fmt, pe.get(ours)), _fmt(fmt, p.get(theirs))]
        lines.append("| " + " | ".join(cells) + " |")
    if paper:
        lines += ["", f"Paper: `paper/results_fleet_{fleet}.csv` (one 10-hour episode, seed 0)."]
    return "\n".join(lines) + "\n"


def episodes_csv(runs: list[Run]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    columns = _with_patience(EPISODE_COLUMNS, runs[0].results if runs else [])
    w.writerow(["fleet", "policy", "seed", "episode", *columns])
    for run in runs:
        for e, res in enumerate(run.results):
            s = res.scalars()
            values = (repr(float(s[k])) if isinstance(s[k], float) else s[k] for k in columns)
            w.writerow([run.fleet, run.policy, "" if run.seed is None else run.seed, e, *values])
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


def sample_paths(runs: list[Run], scenario: Scenario, interval_s: int) -> dict[str, np.ndarray]:
    decisions = max((r.results[0].decisions for r in runs), default=0)
    arrays = {"zone_ids": np.array(scenario.zone_ids, np.int64),
              "decision_t": np.arange(decisions, dtype=np.int64) * interval_s}
    for run in runs:
        if f"p/{run.fleet}/{run.policy}" in arrays:
            continue  # a learned policy's later seeds: the path shown is its first seed's
        arrays[f"p/{run.fleet}/{run.policy}"] = run.results[0].samples_p
        arrays[f"v/{run.fleet}/{run.policy}"] = run.results[0].samples_v
    return arrays


SUMMARY_KEYS = ("avg_wait_min", "evmt_miles")


def summary(met: dict) -> dict:
    """The headline numbers per fleet and policy: what ``dvc exp show`` lists for each experiment."""
    return {f: {name: {k: m[k] for k in SUMMARY_KEYS} for name, m in fm.items()} for f, fm in met["fleets"].items()}


OUTPUT_NAMES = ("metrics.json", "summary.json", "episodes.csv", "sample_paths.npz", "tables")


def output_paths(out: Path) -> list[Path]:
    return [out / n for n in OUTPUT_NAMES]


def write_outputs(out: Path, runs: list[Run], scenario: Scenario, settings: dict, alpha: float, interval_s: int,
                  other_network: dict | None = None, backpressure: list[dict] | None = None,
                  replay: dict | None = None) -> dict:
    met = metrics(runs, settings)
    met["other_network"] = other_network
    met["backpressure_readings"] = backpressure
    if replay is not None:  # only with eval.arrivals: replay, so that the default run keeps its bytes
        from sim.replay import rankings

        met["replay"] = {**replay, "rankings": {f: rankings(met["fleets"][f], fm) for f, fm in replay["fleets"].items()}}
    with atomic_outputs(*output_paths(out)) as tmp:
        metrics_json, summary_json, episodes, paths, tables = tmp
        metrics_json.write_text(dumps_json(met))
        summary_json.write_text(dumps_json(summary(met)))
        episodes.write_text(episodes_csv(runs))
        write_npz(paths, sample_paths(runs, scenario, interval_s))
        tables.mkdir()
        for f, fleet_metrics in met["fleets"].items():
            header, rows = table_rows(fleet_metrics, int(f), alpha)
            (tables / f"fleet_{f}.csv").write_text(table_csv(header, rows))
            (tables / f"fleet_{f}.md").write_text(table_markdown(fleet_metrics, int(f), alpha, settings["episodes"]))
    return met


# ----------------------------------------------------------------------- CLI
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m sim.evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", type=Path, default=params_mod.PARAMS_FILE)
    ap.add_argument("--model-dir", type=Path, default=MODEL_DIR, help=f"demand model directory (default {MODEL_DIR})")
    ap.add_argument("--out", type=Path, default=OUT_DIR)
    ap.add_argument("--fleets", type=fleets_mod.arg, nargs="+", help="override eval.fleets (vehicles, or e.g. 1.25x)")
    ap.add_argument("--episodes", type=int, help="override eval.episodes")
    ap.add_argument("--seed", type=int, help="override eval.seed")
    ap.add_argument("--policies", nargs="+", help="override eval.policies")
    ap.add_argument("--models-dir", type=Path, default=MODELS_DIR, help="where learned policies find their weights")
    ap.add_argument("--alt-model-dir", type=Path, default=None,
                    help="the same demand on the other distance reading: the benchmarks run there too")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    prm = params_mod.load(args.params)
    overrides = {k: v for k, v in (("fleets", args.fleets), ("episodes", args.episodes), ("seed", args.seed),
                                    ("policies", args.policies)) if v is not None}
    if overrides:  # re-validate so that a bad override is reported like a bad params file
        raw = prm.model_dump(mode="python")
        raw["eval"].update(overrides)
        prm = params_mod.validate(raw, Path("command line"))
    ev, sp = prm.eval, prm.sim
    config = PolicyConfig.from_params(sp, args.models_dir)
    from sim.seeds import training_seeds

    seeds = training_seeds(prm.seed, prm.ppo.seeds)
    factories = policy_factories(list(ev.policies), config, seeds)
    scenario = load_model_dir(args.model_dir)
    scenario.check_horizon(sp.horizon_s)  # before any output is touched
    sizes = fleets_mod.resolve(list(ev.fleets), scenario, sp.horizon_s)
    fleets = list(sizes.values())
    alt_model = demand_model.read(args.alt_model_dir) if args.alt_model_dir is not None else None
    replay_arrivals = None
    if ev.arrivals == "replay":  # the recorded trips checked before minutes of Poisson episodes
        from sim.replay import evaluation_episodes

        replay_arrivals, replay_info = evaluation_episodes(args.model_dir, scenario, sp.horizon_s, sp.patience_s,
                                                           ev.replay_trip_time)
    prepare_outputs(*output_paths(args.out))  # before minutes of episodes, not after
    t0 = time.perf_counter()
    from sim import fanout

    fan = dict(workers=prm.ray.workers, address=prm.ray.address)
    with fanout.session(**fan):
        runs = evaluate(scenario, fleets, factories, ev.episodes, ev.seed, sp.horizon_s,
                        sp.rebalance_interval, sp.obs_due_intervals, clip=sp.invalid_action == "clip", **fan,
                        patience_s=sp.patience_s)
        other = None
        if alt_model is not None:
            alt = Scenario.from_model(alt_model, source=str(args.alt_model_dir))
            bench = {name: f for name, f in factories.items() if name in BENCHMARKS}
            alt_runs = evaluate(alt, fleets, bench, ev.episodes, ev.seed, sp.horizon_s, sp.rebalance_interval,
                                sp.obs_due_intervals, clip=sp.invalid_action == "clip", **fan,
                                patience_s=sp.patience_s)
            other = {"scenario": str(args.alt_model_dir), "distance": alt_model.info.get("distance"),
                     "fleets": metrics(alt_runs, {})["fleets"]}
        replay = None
        if replay_arrivals is not None:
            replay_runs = evaluate(scenario, fleets, factories, len(replay_arrivals), ev.seed, sp.horizon_s,
                                   sp.rebalance_interval, sp.obs_due_intervals, clip=sp.invalid_action == "clip",
                                   **fan, patience_s=sp.patience_s, arrivals=replay_arrivals)
            replay = replay_block(replay_runs, replay_info, demand_model.read(args.model_dir).info.get("source"))
    settings = {
        "scenario": str(args.model_dir),
        "zones": list(scenario.zone_ids),
        "episodes": ev.episodes, "seed": ev.seed, "horizon_s": sp.horizon_s,
        "rebalance_interval": sp.rebalance_interval, "neighbors": sp.neighbors, "alpha": prm.alpha,
        "baseline": BASELINE,
    }
    if sp.patience_s is not None:  # only then, so that a run without patience keeps its bytes
        settings["patience_s"] = sp.patience_s
    if any(POLICIES[name].learned for name in ev.policies):
        settings["training_seeds"] = seeds
    if any(fleets_mod.factor(f) is not None for f in ev.fleets):  # which absolute fleet each size became
        settings["fleet_sizes"] = {str(spec): m for spec, m in sizes.items()}
    settings.update(bins_settings(scenario, sp.horizon_s))
    readings = None
    if "BackPressure" in ev.policies:
        readings = backpressure_readings(scenario, fleets, config, sp.horizon_s, sp.rebalance_interval)
    if replay is not None:
        settings["arrivals"] = "replay"
    write_outputs(args.out, runs, scenario, settings, prm.alpha, sp.rebalance_interval, other, readings, replay)
    print(f"wrote {args.out}/metrics.json and tables in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    run_main(main)
