"""Stage ``sweep``: the paper's alpha trade-off (Table 1's PPO rows and Figure 4).

One PPO policy per alpha in ``ppo.sweep.alphas`` (``ppo.sweep.seeds`` of them: training seeds
``seed``, ``seed + 1``, ...) at fleet ``ppo.sweep.fleet`` (by default the first of ``eval.fleets``,
so a relative fleet such as ``"1.25x"`` on the whole network is swept too), into
``models/sweep/alpha_<a>/fleet_<m>/seed_<s>/``, then each evaluated beside MaxWeight on the test
episodes of the ``eval`` section (the same passengers as the ``evaluate`` stage).

Where each alpha's policy starts (``ppo.sweep.warm_start``, :func:`start`):

* ``below`` (default): an alpha under the top-level ``alpha`` fine-tunes the train stage's policy of
  the same fleet and seed for ``ppo.sweep.warm_iterations`` (100 with the default profile), its
  weights and observation statistics kept, its optimiser and reward scaling fresh; the top-level
  alpha's row is that policy itself; an alpha above it trains from scratch for ``ppo.sweep.iterations``
  (400). Why the split: at fleet 1,000 the main policy (alpha 10) fine-tuned 100 iterations waited
  0.376 / 0.467 / 0.318 times as long as MaxWeight at alpha 0.01 / 0.1 / 1 (the paper 0.37 / 0.53 /
  0.62), where policies from scratch (400 iterations) waited only 0.029 / 0.025 / 0.17 times as long;
  but fine-tuned to alpha 1,000 it kept driving 0.79 (100 iterations) or 0.71 (200) of MaxWeight's
  empty miles, where from scratch it learns to stop rebalancing (0.16; the paper 0.13).
* ``all``: every other alpha fine-tunes the train stage's policy.
* ``none``: every alpha trains from scratch, as the paper does (the paper's waits are then not
  reproduced below alpha 10: ours are shorter).

Warm starts make the sweep depend on the train stage's policies (``models/ppo``) and on the
top-level ``alpha`` (dvc.yaml), so ``dvc exp run -S alpha=100`` reruns it around alpha 100.

Writes ``results/sweep/metrics.json``: ``{"fleet": m, "alphas": {"<a>": <metrics as in evaluate,
with seeds and across_seeds>}, "baseline": <MaxWeight>, "settings": ...}`` (``settings.start``: per
alpha ``main``, ``warm`` or ``scratch``, and the iterations of each), and
``results/sweep/summary.json``, its headline (the DVC metric): per alpha the average wait, EVMT and
both ratios to MaxWeight.

One seed per alpha by default, where the train stage uses ``ppo.seeds`` (3): six alphas at three
seeds would take more than the whole train stage.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import config as params_mod
from common.errors import UserError, run_main
from common.io import atomic_outputs, prepare_outputs, write_json
from common.paths import MODEL_DIR, MODELS_DIR

OUT = Path("results/sweep/metrics.json")
SUMMARY = OUT.with_name("summary.json")
SUMMARY_KEYS = ("avg_wait_min", "evmt_miles", "rel_cost_wait", "rel_evmt")
MODELS = Path("models/sweep")


def alpha_dir(alpha: float) -> Path:
    return MODELS / f"alpha_{alpha:g}"


def start(alpha: float, main_alpha: float, warm_start: str) -> str:
    """Where the sweep's policy for ``alpha`` starts: ``main`` (it is the train stage's policy),
    ``warm`` (it fine-tunes that policy) or ``scratch`` (``ppo.sweep.warm_start``, module docstring)."""
    if warm_start == "none":
        return "scratch"
    if alpha == main_alpha:
        return "main"
    return "warm" if warm_start == "all" or alpha < main_alpha else "scratch"


def main_policy(fleet: int, seed: int) -> Path:
    """The train stage's ``policy.pt`` for (fleet, seed): a fine-tuning's start, or the main alpha's row."""
    from sim.policies.ppo import policy_path

    return policy_path(MODELS_DIR, fleet, seed)


def policy_file(alpha: float, main_alpha: float, warm_start: str, fleet: int, seed: int) -> Path:
    """The ``policy.pt`` that is the sweep's policy for ``alpha`` (the train stage's for ``main``)."""
    from sim.policies.ppo import run_dir

    if start(alpha, main_alpha, warm_start) == "main":
        return main_policy(fleet, seed)
    return run_dir(alpha_dir(alpha), fleet, seed) / "policy.pt"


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
    spec = params.sweep_fleet
    scenario = load_model_dir(MODEL_DIR)  # for the fleet's size now, and for the evaluation after training
    fleet = fleets.resolve([spec], scenario, params.sim.horizon_s)[spec]
    starts = {a: start(a, params.alpha, sw.warm_start) for a in sw.alphas}
    budget = {"scratch": sweep_iterations(params.ppo, False, fleet, spec),
              "warm": sweep_iterations(params.ppo, True, fleet, spec), "main": 0}
    jobs = [{"params_file": "params.yaml", "model_dir": str(MODEL_DIR), "fleet": fleet, "fleet_spec": spec,
             "alpha": a, "seed": s, "out": str(run_dir(alpha_dir(a), fleet, s)), "iterations": budget[starts[a]],
             **({"init": str(main_policy(fleet, s))} if starts[a] == "warm" else {})}
            for a in sw.alphas if starts[a] != "main" for s in seeds]
    jobs.sort(key=lambda j: -j["iterations"])  # the longest first: two workers then finish together
    if "main" in starts.values():  # the train stage's own policies are the top-level alpha's row
        for s in seeds:
            path = main_policy(fleet, s)
            if not path.exists():
                raise UserError(f"{path}: no train-stage policy for the sweep's alpha {params.alpha:g} at fleet "
                                f"{fleet}, seed {s} (run the train stage; ppo.sweep.warm_start: none trains it here)")
    MODELS.mkdir(parents=True, exist_ok=True)  # the stage's output, even when every row is the train stage's
    fan = dict(workers=params.ray.workers, address=params.ray.address)
    with fanout.session(**fan):
        run_jobs(jobs, params.ray)
        train_s = time.perf_counter() - t0

        config = PolicyConfig.from_params(params.sim)
        factories: dict = policy_factories([BASELINE], config)
        for a in sw.alphas:
            factories[f"PPO({a:g})"] = {
                s: (lambda sc, _a=a, _s=s: PPO.load(policy_file(_a, params.alpha, sw.warm_start, sc.fleet, _s), sc))
                for s in seeds}
        ev = params.eval
        runs = evaluate(scenario, [fleet], factories, ev.episodes, ev.seed, params.sim.horizon_s,
                        params.sim.rebalance_interval, due_intervals=params.sim.obs_due_intervals,
                        log=lambda m: print(m, file=sys.stderr), patience_s=params.sim.patience_s, **fan)
    settings = {"episodes": ev.episodes, "seed": ev.seed, "profile": params.ppo.profile,
                "iterations": budget["scratch"], "warm_iterations": budget["warm"], "warm_start": sw.warm_start,
                "main_alpha": params.alpha, "start": {f"{a:g}": starts[a] for a in sw.alphas},
                "alphas": sw.alphas, "training_seeds": seeds}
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
    print(f"sweep: {len(jobs)} policies trained in {train_s:.0f} s, "
          f"{time.perf_counter() - t0:.0f} s in all", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
