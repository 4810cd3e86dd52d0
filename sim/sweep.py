"""Stage ``sweep``: the paper's alpha trade-off (Table 1's PPO rows and Figure 4), ``python -m sim.sweep``.

One PPO policy per alpha in ``ppo.sweep.alphas`` and seed (``ppo.sweep.seeds`` of them) at fleet
``ppo.sweep.fleet`` (by default the first of ``eval.fleets``), the jobs of
:func:`sim.ppo.jobs.sweep_jobs` (``python -m config --resolved`` lists them), then each evaluated
beside MaxWeight on the test episodes of the ``eval`` section (the passengers of the ``evaluate``
stage). Outputs: :mod:`common.contracts.sweep`.

Where each alpha's policy starts (``ppo.sweep.warm_start``, :func:`sim.ppo.jobs.start`):

* ``below``: an alpha under the top-level ``alpha`` fine-tunes the train stage's policy of the same
  fleet and seed for ``ppo.sweep.warm_iterations``, its weights and observation statistics kept, its
  optimiser and reward scaling fresh; the top-level alpha's row is that policy itself; an alpha above
  it trains from scratch for ``ppo.sweep.iterations``. A fine-tuned policy keeps the main policy's
  habits (it learns to wait less than MaxWeight quickly from there), while stopping rebalancing at a
  large alpha is learnt faster from scratch (docs/paper.md).
* ``all``: every other alpha fine-tunes the train stage's policy.
* ``none``: every alpha trains from scratch, as the paper does.

Warm starts make the sweep depend on the train stage's policies (``models/ppo``) and on the
top-level ``alpha`` (dvc.yaml), so ``dvc exp run -S alpha=100`` reruns it around alpha 100.
"""

from __future__ import annotations

import sys
import time

from common.contracts import sweep as contract
from common.contracts import training
from common.errors import UserError, run_main
from common.io import atomic_outputs, prepare_outputs
from common.params import load
from common.paths import MODEL_DIR
from sim.ppo.jobs import MAIN, start, sweep_jobs
from sim.schema import SweepView


def policy_file(alpha: float, main_alpha: float, warm_start: str, fleet: int, seed: int):
    """The ``policy.pt`` that is the sweep's policy for ``alpha`` (the train stage's for ``main``)."""
    if start(alpha, main_alpha, warm_start) == MAIN:
        return training.policy_path(fleet, seed)
    return training.run_dir(contract.alpha_dir(alpha), fleet, seed) / training.POLICY


def main() -> None:
    from sim import fanout
    from sim.evaluation.running import EvalSpec, Reads, evaluate
    from sim.evaluation.metrics import BASELINE, metrics
    from sim.policies import PolicyConfig
    from sim.policies.ppo import PPO
    from sim.policies.registry import make_policy
    from sim.scenario import load_model_dir
    from sim.seeds import training_seeds
    from sim.train import run_jobs

    params = load(SweepView)
    ppo = params.ppo.resolved()
    sw = ppo.sweep
    prepare_outputs(*contract.outputs())
    t0 = time.perf_counter()
    seeds = training_seeds(params.seed, sw.seeds)
    jobs = sweep_jobs(params)
    scenario = load_model_dir(MODEL_DIR)  # the evaluation's, after training
    fleet = jobs[0].fleet if jobs else sweep_fleet_size(params, scenario)
    starts = {a: start(a, params.alpha, sw.warm_start) for a in sw.alphas}
    if MAIN in starts.values():  # the train stage's own policies are the top-level alpha's row
        for s in seeds:
            path = training.policy_path(fleet, s)
            if not path.exists():
                raise UserError(f"{path}: no train-stage policy for the sweep's alpha {params.alpha:g} at fleet "
                                f"{fleet}, seed {s} (run the train stage; ppo.sweep.warm_start: none trains it here)")
    contract.MODELS.mkdir(parents=True, exist_ok=True)  # the stage's output, even when every row is the train stage's
    fan = dict(workers=params.ray.workers, address=params.ray.address)
    with fanout.session(**fan):
        run_jobs(jobs, params.ray)
        train_s = time.perf_counter() - t0
        config = PolicyConfig(sim=params.sim)
        factories: dict = {BASELINE: lambda sc: make_policy(BASELINE, sc, config)}
        for a in sw.alphas:
            factories[f"PPO({a:g})"] = {
                s: Reads(lambda sc, _a=a, _s=s: PPO.load(policy_file(_a, params.alpha, sw.warm_start, sc.fleet, _s),
                                                          sc),
                         lambda m, _a=a, _s=s: [str(policy_file(_a, params.alpha, sw.warm_start, m, _s))])
                for s in seeds}
        spec = EvalSpec.from_params(params)
        runs = evaluate(scenario, [fleet], factories, spec, log=lambda m: print(m, file=sys.stderr), **fan)
    settings = {"episodes": params.eval.episodes, "seed": params.eval.seed, "profile": params.ppo.profile,
                "iterations": sw.iterations, "warm_iterations": sw.warm_iterations, "warm_start": sw.warm_start,
                "main_alpha": params.alpha, "start": {f"{a:g}": starts[a] for a in sw.alphas},
                "alphas": sw.alphas, "training_seeds": seeds}
    fleet_metrics = metrics(runs, settings)["fleets"][str(fleet)]
    out = {
        "fleet": fleet,
        **({"fleet_spec": params.sweep_fleet} if params.sweep_fleet != fleet else {}),
        "alphas": {f"{a:g}": fleet_metrics[f"PPO({a:g})"] for a in sw.alphas},
        "baseline": fleet_metrics[BASELINE],
        "settings": settings,
    }
    with atomic_outputs(*contract.outputs()) as tmp:
        contract.write(tmp, out)
    print(f"sweep: {len(jobs)} policies trained in {train_s:.0f} s, "
          f"{time.perf_counter() - t0:.0f} s in all", file=sys.stderr)


def sweep_fleet_size(params, scenario) -> int:
    from sim import fleets

    spec = params.sweep_fleet
    return fleets.resolve([spec], scenario, params.sim.horizon_s)[spec]


if __name__ == "__main__":
    run_main(main)
