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
* ``summary.json``: average wait and EVMT per fleet and policy (the DVC metric
  that ``dvc exp show`` lists).
* ``tables/fleet_<m>.csv`` and ``tables/fleet_<m>.md``: our numbers beside the
  paper's Tables 1/2 (``paper/results_fleet_<m>.csv``; PPO at the
  top-level alpha). A directory, so that the stage's outputs do not depend on
  ``eval.fleets``.
* ``episodes.csv``: one row per fleet, policy and episode.
* ``sample_paths.npz``: p_i and v_i at every decision of episode 0, per fleet
  and policy (keys ``p/<m>/<policy>``, ``v/<m>/<policy>``, ``decision_t``,
  ``zone_ids``), written with fixed zip timestamps so the bytes are deterministic.

All files are written atomically; wall times go to stdout only, so the same
inputs give the same bytes.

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
from common.io import atomic_outputs, dumps_json, prepare_outputs
from common.paths import MODEL_DIR, MODELS_DIR, PAPER_DIR
from sim import fleets as fleets_mod
from sim.arrivals import episode_seed_sequence, paper_episode, sample_episode
from sim.core import EpisodeResult
from sim.policies import Policy, PolicyConfig
from sim.policies.registry import BENCHMARKS, check_names, make_policy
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


# ------------------------------------------------------------------- running
def policy_factories(names: list[str], config: PolicyConfig) -> dict[str, PolicyFactory]:
    """Factories for the named policies (a UserError for an unknown name)."""
    return {name: (lambda sc, _n=name: make_policy(_n, sc, config)) for name in check_names(names)}


def evaluate(
    scenario: Scenario, fleets: list[int], factories: dict[str, PolicyFactory], episodes: int, seed: int,
    horizon_s: int, interval_s: int, due_intervals: int = 3, clip: bool = False, log=print,
) -> list[Run]:
    """Run every policy at every fleet size on the same ``episodes`` test episodes, then the paper's."""
    arrivals = [sample_episode(scenario.lam, horizon_s, episode_seed_sequence(seed, e)) for e in range(episodes)]
    arrivals.append(paper_episode(scenario.lam, horizon_s))  # the last of the batch
    runs = []
    for fleet in fleets:
        sc = scenario.with_fleet(fleet)
        for name, factory in factories.items():
            policy = factory(sc)
            policy.reset()
            t0 = time.perf_counter()
            results: list[EpisodeResult] = []
            for lo in range(0, len(arrivals), MAX_BATCH):
                results += run_episodes(sc, policy, arrivals[lo : lo + MAX_BATCH], horizon_s, interval_s,
                                        due_intervals=due_intervals, clip=clip)
            wall = time.perf_counter() - t0
            decisions = sum(r.decisions for r in results)
            paper = results.pop()
            runs.append(Run(fleet, name, results, policy.diagnostics(), wall, decisions, paper))
            log(f"fleet {fleet:>5} {name:<13} {episodes} episodes in {wall:7.3f} s "
                f"({1e6 * wall / max(decisions, 1):8.1f} us/decision incl. simulation); "
                f"avg wait {np.mean([r.avg_wait_min for r in results]):8.3f} min, "
                f"EVMT {np.mean([r.evmt_miles for r in results]):9.1f} mi")
    return runs


def backpressure_readings(scenario: Scenario, fleets: list[int], config: PolicyConfig, horizon_s: int,
                          interval_s: int) -> list[dict]:
    """Every reading of BackPressure (:data:`sim.policies.backpressure.READINGS`) on the paper's own episode."""
    from sim.policies.backpressure import READINGS, BackPressure

    arrivals = [paper_episode(scenario.lam, horizon_s)]
    out = []
    for reading in READINGS:
        settings = {k: v for k, v in reading.items() if k != "label"}
        cfg = dataclasses.replace(config, **settings)
        fleets_out = {}
        for fleet in fleets:
            sc = scenario.with_fleet(fleet)
            (res,) = run_episodes(sc, BackPressure(sc, cfg), arrivals, horizon_s, interval_s)
            fleets_out[str(fleet)] = {"avg_wait_min": _r(res.avg_wait_min), "rebalance_trips": res.rebalance_trips,
                                      "avg_evmt_per_trip": _r(res.avg_evmt_per_trip)}
        out.append({**reading, "fleets": fleets_out})
    return out


# --------------------------------------------------------------- aggregation
def _ci95(x: np.ndarray) -> list[float] | None:
    if len(x) < 2 or not np.isfinite(x).all():
        return None
    from scipy.stats import t as student_t

    half = float(student_t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    m = float(x.mean())
    return [_r(m - half), _r(m + half)]


def _r(x: float) -> float:
    return float(round(x, 6))


def _per_episode(run: Run, base: Run | None) -> dict[str, np.ndarray]:
    cols = {k: np.array([r.scalars()[k] for r in run.results], dtype=float) for k in EPISODE_COLUMNS}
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
    out = {k: (_r(float(s[k])) if isinstance(s[k], float) else s[k]) for k in PAPER_EPISODE_KEYS}
    out["rel_cost_wait"] = _r(res.total_wait_s / base.total_wait_s) if base and base.total_wait_s > 0 else None
    out["rel_evmt"] = _r(res.evmt_miles / base.evmt_miles) if base and base.evmt_miles > 0 else None
    return out


def metrics(runs: list[Run], settings: dict) -> dict:
    out: dict = {"fleets": {}}
    for fleet in dict.fromkeys(r.fleet for r in runs):
        group = [r for r in runs if r.fleet == fleet]
        base = next((r for r in group if r.policy == BASELINE), None)
        entry = {}
        for run in group:
            cols = _per_episode(run, base)
            m = {}
            for key in METRICS:
                x = cols[key]
                m[key] = _r(float(x.mean())) if np.isfinite(x).all() else None
            m["episodes"] = len(run.results)
            m["ci95"] = {key: _ci95(cols[key]) for key in METRICS}
            if run.diagnostics:
                m["solver"] = run.diagnostics
            if run.paper is not None:
                m["paper_episode"] = _paper_episode(run.paper, base.paper if base else None)
            entry[run.policy] = m
        out["fleets"][str(fleet)] = entry
    out["settings"] = settings
    return out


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
    w.writerow(["fleet", "policy", "episode", *EPISODE_COLUMNS])
    for run in runs:
        for e, res in enumerate(run.results):
            s = res.scalars()
            w.writerow([run.fleet, run.policy, e, *(repr(float(s[k])) if isinstance(s[k], float) else s[k]
                                                      for k in EPISODE_COLUMNS)])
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
                  other_network: dict | None = None, backpressure: list[dict] | None = None) -> dict:
    met = metrics(runs, settings)
    met["other_network"] = other_network
    met["backpressure_readings"] = backpressure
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
    factories = policy_factories(list(ev.policies), config)
    scenario = load_model_dir(args.model_dir)
    sizes = fleets_mod.resolve(list(ev.fleets), scenario)
    fleets = list(sizes.values())
    alt_model = demand_model.read(args.alt_model_dir) if args.alt_model_dir is not None else None
    prepare_outputs(*output_paths(args.out))  # before minutes of episodes, not after
    t0 = time.perf_counter()
    runs = evaluate(scenario, fleets, factories, ev.episodes, ev.seed, sp.horizon_s,
                    sp.rebalance_interval, sp.obs_due_intervals, clip=sp.invalid_action == "clip")
    settings = {
        "scenario": str(args.model_dir),
        "zones": list(scenario.zone_ids),
        "episodes": ev.episodes, "seed": ev.seed, "horizon_s": sp.horizon_s,
        "rebalance_interval": sp.rebalance_interval, "neighbors": sp.neighbors, "alpha": prm.alpha,
        "baseline": BASELINE,
    }
    if any(fleets_mod.factor(f) is not None for f in ev.fleets):  # which absolute fleet each size became
        settings["fleet_sizes"] = {str(spec): m for spec, m in sizes.items()}
    other = None
    if alt_model is not None:
        alt = Scenario.from_model(alt_model, source=str(args.alt_model_dir))
        bench = {name: f for name, f in factories.items() if name in BENCHMARKS}
        alt_runs = evaluate(alt, fleets, bench, ev.episodes, ev.seed, sp.horizon_s, sp.rebalance_interval,
                            sp.obs_due_intervals, clip=sp.invalid_action == "clip")
        other = {"scenario": str(args.alt_model_dir), "distance": alt_model.info.get("distance"),
                 "fleets": metrics(alt_runs, {})["fleets"]}
    readings = None
    if "BackPressure" in ev.policies:
        readings = backpressure_readings(scenario, fleets, config, sp.horizon_s, sp.rebalance_interval)
    write_outputs(args.out, runs, scenario, settings, prm.alpha, sp.rebalance_interval, other, readings)
    print(f"wrote {args.out}/metrics.json and tables in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    run_main(main)
