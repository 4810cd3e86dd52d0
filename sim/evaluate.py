"""Stage ``evaluate``: every policy on the same test episodes, for every fleet size (``python -m sim.evaluate``).

    python -m sim.evaluate [--params params.yaml] [--model-dir data/model] [--alt-model-dir DIR]
                           [--out results/evaluate] [--fleets 1000 600] [--episodes 10]
                           [--seed 0] [--policies MaxWeight None ...] [--models-dir models]

Runs :mod:`sim.evaluation.running` (the Poisson test episodes and the paper's own), turns them into
:mod:`sim.evaluation.metrics`' blocks and writes the set of :mod:`common.contracts.evaluation`.
With ``--alt-model-dir`` (the same demand on the other distance reading) the benchmarks run there
too (``other_network``). With ``eval.arrivals: replay`` every policy also runs on the held-out
weekdays' recorded trips (:mod:`sim.replay`). Policies are looked up by name in
:data:`sim.policies.registry.POLICIES`; learned ones read their weights under ``--models-dir``. All
files are written as one set; wall times go to stderr only, so the same inputs give the same bytes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from common import paper
from common.contracts import demand_model
from common.contracts import evaluation as contract
from common.errors import run_main
from common.io import atomic_outputs, prepare_outputs
from common.params import PARAMS_FILE, load, validate
from common.paths import MODEL_DIR, MODELS_DIR
from sim import fleets as fleets_mod
from sim.schema import EvaluateView


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m sim.evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", type=Path, default=PARAMS_FILE)
    ap.add_argument("--model-dir", type=Path, default=MODEL_DIR, help=f"demand model directory (default {MODEL_DIR})")
    ap.add_argument("--out", type=Path, default=contract.OUT_DIR)
    ap.add_argument("--fleets", type=fleets_mod.arg, nargs="+", help="override eval.fleets (vehicles, or e.g. 1.25x)")
    ap.add_argument("--episodes", type=int, help="override eval.episodes")
    ap.add_argument("--seed", type=int, help="override eval.seed")
    ap.add_argument("--policies", nargs="+", help="override eval.policies")
    ap.add_argument("--models-dir", type=Path, default=MODELS_DIR, help="where learned policies find their weights")
    ap.add_argument("--alt-model-dir", type=Path, default=None,
                    help="the same demand on the other distance reading: the benchmarks run there too")
    return ap.parse_args(argv)


def load_params(args) -> EvaluateView:
    """The stage's params with the command line's overrides, validated like the file."""
    prm = load(EvaluateView, args.params)
    overrides = {k: v for k, v in (("fleets", args.fleets), ("episodes", args.episodes), ("seed", args.seed),
                                    ("policies", args.policies)) if v is not None}
    if overrides:
        raw = prm.model_dump(mode="python")
        raw["eval"].update(overrides)
        prm = validate(EvaluateView, raw, Path("command line"))
    return prm


def model_settings(model: demand_model.DemandModel, scenario, horizon_s: int) -> dict:
    """What the report says of the demand model and the fleet it needs (the fluid bound); the service and
    arrival clock of its trips where they are not the default's (:mod:`common.contracts.modelling_set`)."""
    from common.contracts import modelling_set
    from sim.fluid import binned_summary, fluid_bounds

    info = model.info
    out = {"source": info.get("source"), "month": info.get("month"), "distance": info.get("distance"),
           "travel_time": info.get("travel_time"), "speed_mph": float(model.speed_mph),
           "expected_arrivals_per_10h": info.get("expected_arrivals_per_10h"),
           "fluid_bound": fluid_bounds(scenario.lam, scenario.tt, scenario.dist).as_dict(),
           **modelling_set.fields(modelling_set.of(info, "the demand model's model.json"))}
    if scenario.n_bins > 1:
        out["bins"] = [{"start": demand_model.clock(a), "end": demand_model.clock(b)} for a, b in scenario.bins]
        out["bins_fluid_bound"] = binned_summary(scenario, horizon_s)
    return out


def check_batch_memory(scenario, sp, episodes: int, workers: int) -> None:
    """Refuse, in one line, test episodes that ``workers`` policy runs at once could not hold: each batches all
    ``episodes`` (and the paper's) in memory (:func:`sim.core.episode_bytes`)."""
    from common.machine import check_memory
    from sim.core import episode_bytes

    # each policy run at once holds a batch, and the stage holds the drawn episodes it hands them
    need = (episodes + 1) * episode_bytes(scenario, sp.horizon_s, sp.rebalance_interval) * (max(1, workers) + 1)
    check_memory(need, f"eval.episodes = {episodes} test episodes of sim.horizon_s = {sp.horizon_s} s, "
                 f"{max(1, workers)} policy runs at once (ray.workers)",
                 "lower eval.episodes, ray.workers or sim.horizon_s")


def main(argv: list[str] | None = None) -> None:
    from sim import fanout
    from sim.evaluation.metrics import episode_rows, metrics, sample_paths
    from sim.evaluation.running import EvalSpec, evaluate, policy_factories
    from sim.policies import PolicyConfig
    from sim.policies.registry import BENCHMARKS, POLICIES
    from sim.scenario import Scenario
    from sim.seeds import training_seeds

    args = parse_args(sys.argv[1:] if argv is None else argv)
    prm = load_params(args)
    ev, sp = prm.eval, prm.sim
    seeds = training_seeds(prm.seed, prm.ppo.resolved().seeds)
    config = PolicyConfig(sim=sp, models_dir=str(args.models_dir), alpha=prm.alpha)
    factories = policy_factories(list(ev.policies), config, seeds)
    model = demand_model.read(args.model_dir)
    scenario = Scenario.from_model(model, source=str(args.model_dir))
    scenario.check_horizon(sp.horizon_s)  # before any output is touched
    check_batch_memory(scenario, sp, ev.episodes, prm.ray.workers)
    sizes = fleets_mod.resolve(list(ev.fleets), scenario, sp.horizon_s)
    fleets = list(sizes.values())
    alt_model = demand_model.read(args.alt_model_dir) if args.alt_model_dir is not None else None
    replay_arrivals = None
    if ev.arrivals == "replay":  # the recorded trips checked before minutes of Poisson episodes
        from sim.replay import evaluation_episodes

        replay_arrivals, replay_info = evaluation_episodes(args.model_dir, scenario, sp.horizon_s, sp.patience_s,
                                                           ev.replay_trip_time)
    prepare_outputs(*contract.paths(args.out))  # before minutes of episodes, not after
    t0 = time.perf_counter()
    spec = EvalSpec.from_params(prm)
    fan = dict(workers=prm.ray.workers, address=prm.ray.address)
    with fanout.session(**fan):
        runs = evaluate(scenario, fleets, factories, spec, **fan)
        other = None
        if alt_model is not None:
            alt = Scenario.from_model(alt_model, source=str(args.alt_model_dir))
            bench = {name: f for name, f in factories.items() if name in BENCHMARKS}
            alt_runs = evaluate(alt, fleets, bench, spec, **fan)
            other = {"scenario": str(args.alt_model_dir), "distance": alt_model.info.get("distance"),
                     "fluid_bound": model_settings(alt_model, alt, sp.horizon_s)["fluid_bound"],
                     "fleets": metrics(alt_runs, {})["fleets"]}
        replay = None
        if replay_arrivals is not None:
            from sim.replay import replay_block

            replay_runs = evaluate(scenario, fleets, factories, spec, **fan, arrivals=replay_arrivals)
            replay = replay_block(metrics(replay_runs, {})["fleets"], replay_info,
                                  model.info.get("source"))
    settings = {
        "scenario": str(args.model_dir), "zones": list(scenario.zone_ids), "episodes": ev.episodes, "seed": ev.seed,
        "horizon_s": sp.horizon_s, "rebalance_interval": sp.rebalance_interval, "neighbors": sp.neighbors,
        "alpha": prm.alpha, "baseline": contract.BASELINE, "model": model_settings(model, scenario, sp.horizon_s),
    }
    if sp.patience_s is not None:
        settings["patience_s"] = sp.patience_s
    if any(POLICIES[name].learned for name in ev.policies):
        settings["training_seeds"] = seeds
    settings["fleet_sizes"] = {str(s): m for s, m in sizes.items()}  # which absolute fleet each size became
    if replay is not None:
        settings["arrivals"] = "replay"
    met = metrics(runs, settings)
    met["other_network"] = other
    met["policies"] = {name: {"color": cls.color, "learned": cls.learned} for name, cls in POLICIES.items()}
    if replay is not None:
        from sim.replay import rankings

        met["replay"] = {**replay,
                         "rankings": {f: rankings(met["fleets"][f], fm) for f, fm in replay["fleets"].items()}}
    patience = sp.patience_s is not None
    tables = {f: paper.table(int(f), prm.alpha) for f in met["fleets"]}
    with atomic_outputs(*contract.paths(args.out)) as tmp:
        contract.write(tmp, met, episode_rows(runs), patience, sample_paths(runs, scenario.zone_ids,
                                                                             sp.rebalance_interval), tables, prm.alpha)
    print(f"wrote {args.out}/metrics.json and tables in {time.perf_counter() - t0:.1f} s", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
