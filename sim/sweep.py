"""Stage ``sweep``: the paper's alpha trade-off (Table 1's PPO rows and Figure 4).

Trains ``ppo.sweep.seeds`` PPO policies per alpha in ``ppo.sweep.alphas`` at fleet
``ppo.sweep.fleet`` (by default the first of ``eval.fleets``, so a relative fleet such as
``"1.25x"`` on the whole network is swept too; training seeds ``seed``, ``seed + 1``, ...; Ray tasks, ``ray.workers`` at a
time; the ``ppo`` profile with :func:`sim.train.sweep_iterations`: ``ppo.sweep.iterations``,
else the profile's sweep budget, 400 for the default profile), into
``models/sweep/alpha_<a>/fleet_<m>/seed_<s>/``, then evaluates each beside MaxWeight
on the test episodes of the ``eval`` section (the same passengers as the
``evaluate`` stage). Writes ``results/sweep/metrics.json``:
``{"fleet": m, "alphas": {"<a>": <metrics as in evaluate, with seeds and across_seeds>},
"baseline": <MaxWeight>, "settings": ...}``, and ``results/sweep/summary.json``, its headline
(the DVC metric): per alpha the average wait, EVMT and both ratios to MaxWeight.

One seed per alpha by default, where the train stage uses ``ppo.seeds`` (3): six alphas at three
seeds would take more than the whole train stage. With the default profile the sweep's policies
train 400 iterations, half the train stage's 800, so its alpha = 10 policy is not the train stage's
first seed (with ``ppo.sweep.iterations`` equal to the main budget it is, bit for bit).

It reads ``ppo.sweep`` rather than the top-level ``alpha``, so
``dvc exp run -S alpha=100`` does not rerun it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import config as params_mod
from common.errors import run_main
from common.io import atomic_outputs, prepare_outputs, write_json
from common.paths import MODEL_DIR

OUT = Path("results/sweep/metrics.json")
SUMMARY = OUT.with_name("summary.json")
SUMMARY_KEYS = ("avg_wait_min", "evmt_miles", "rel_cost_wait", "rel_evmt")
MODELS = Path("models/sweep")


def alpha_dir(alpha: float) -> Path:
    return MODELS / f"alpha_{alpha:g}"


def main() -> None:
    from sim import fanout, fleets
    from sim.evaluate import BASELINE, evaluate, metrics, policy_factories
    from sim.policies import PolicyConfig
    from sim.policies.ppo import PPO, run_dir
    from sim.scenario import load_model_dir
    from sim.seeds import training_seeds
    from sim.train import run_jobs, sweep_iterations

    params = params_mod.load()
    sw = params.ppo.sweep
    prepare_outputs(OUT, SUMMARY)
    t0 = time.perf_counter()
    seeds = training_seeds(params.seed, sw.seeds)
    iterations = sweep_iterations(params.ppo)
    spec = params.sweep_fleet
    scenario = load_model_dir(MODEL_DIR)  # for the fleet's size now, and for the evaluation after training
    fleet = fleets.resolve([spec], scenario, params.sim.horizon_s)[spec]
    jobs = [{"params_file": "params.yaml", "model_dir": str(MODEL_DIR), "fleet": fleet, "fleet_spec": spec,
             "alpha": a, "seed": s, "out": str(run_dir(alpha_dir(a), fleet, s)), "iterations": iterations}
            for a in sw.alphas for s in seeds]
    fan = dict(workers=params.ray.workers, address=params.ray.address)
    with fanout.session(**fan):
        run_jobs(jobs, params.ray)
        train_s = time.perf_counter() - t0

        config = PolicyConfig.from_params(params.sim)
        factories: dict = policy_factories([BASELINE], config)
        for a in sw.alphas:
            factories[f"PPO({a:g})"] = {
                s: (lambda sc, _a=a, _s=s: PPO.load(run_dir(alpha_dir(_a), sc.fleet, _s) / "policy.pt", sc))
                for s in seeds}
        ev = params.eval
        runs = evaluate(scenario, [fleet], factories, ev.episodes, ev.seed, params.sim.horizon_s,
                        params.sim.rebalance_interval, due_intervals=params.sim.obs_due_intervals,
                        log=lambda m: print(m, file=sys.stderr), patience_s=params.sim.patience_s, **fan)
    settings = {"episodes": ev.episodes, "seed": ev.seed, "profile": params.ppo.profile,
                "iterations": iterations, "alphas": sw.alphas, "training_seeds": seeds}
    fleet_metrics = metrics(runs, settings)["fleets"][str(fleet)]
    out = {
        "fleet": fleet,
        **({"fleet_spec": spec} if spec != fleet else {}),
        "alphas": {f"{a:g}": fleet_metrics[f"PPO({a:g})"] for a in sw.alphas},
        "baseline": fleet_metrics[BASELINE],
        "settings": settings,
    }
    summary = {f"alpha_{a}": {k: m[k] for k in SUMMARY_KEYS} for a, m in out["alphas"].items()}
    with atomic_outputs(OUT, SUMMARY) as (tmp, tmp_summary):
        write_json(tmp, out)
        write_json(tmp_summary, summary)
    print(f"sweep: {len(sw.alphas)} policies trained in {train_s:.0f} s, "
          f"{time.perf_counter() - t0:.0f} s in all", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
