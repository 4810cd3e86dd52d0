"""Every training job of the ``train`` and ``sweep`` stages, with the settings it runs with.

One function builds them (:func:`train_jobs`, :func:`sweep_jobs`) and the stages run exactly what it
returns; ``python -m config --resolved`` prints the same list (:func:`describe`), so what a run will do
can be read before it starts and cannot disagree with what it does.

The train stage trains ``ppo.seeds`` policies (seeds ``seed``, ``seed + 1``, ...) per fleet of
``eval.fleets`` at the top-level ``alpha``, ``ppo.iterations`` each. The sweep trains one policy per
alpha of ``ppo.sweep.alphas`` and seed of its ``seeds`` at ``ppo.sweep.fleet``; where each starts is
:func:`start`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from common.contracts import sweep as sweep_contract
from common.contracts import training as contract
from common.paths import MODEL_DIR
from sim.ppo.settings import EnvSpec, PPOConfig, config_for, spec_for
from sim.schema import SimParams
from sim.seeds import training_seeds

SCRATCH, WARM, MAIN = "scratch", "warm", "main"


@dataclass(frozen=True)
class Job:
    """One training run: what it trains for, how, where it starts and where it writes."""

    stage: str  # train | sweep
    fleet: int  # vehicles
    fleet_spec: int | str  # as eval.fleets (or ppo.sweep.fleet) writes it
    alpha: float
    seed: int
    start: str  # scratch | warm (fine-tunes ``init``)
    config: PPOConfig
    spec: EnvSpec
    out: str  # the run's folder (common.contracts.training)
    live: str | None  # its training log (the train stage's runs only)
    sim: SimParams  # the sim params: the validation's MaxWeight is built from them
    profile: str | None  # the ppo.profile its settings came from (None: the ppo values as written)
    work: str  # where it trains when its settings are new, less .run-<digest> (contract.work_stem)
    init: str | None = None  # the policy.pt a warm start starts from
    model_dir: str = str(MODEL_DIR)

    @property
    def tag(self) -> str:
        return f"fleet {self.fleet}, alpha {self.alpha:g}, seed {self.seed}"


def start(alpha: float, main_alpha: float, warm_start: str) -> str:
    """Where the sweep's policy for ``alpha`` starts (``ppo.sweep.warm_start``): ``main`` (it is the train
    stage's policy, at the top-level alpha), ``warm`` (it fine-tunes that policy) or ``scratch``."""
    if warm_start == "none":
        return SCRATCH
    if alpha == main_alpha:
        return MAIN
    return WARM if warm_start == "all" or alpha < main_alpha else SCRATCH


def fleet_sizes(specs: list, model_dir: Path, horizon_s: int, need_model: bool = True) -> dict:
    """{as written: vehicles} (:func:`sim.fleets.resolve`); a relative size is None when the model is
    not there yet and ``need_model`` is False (``--resolved`` before anything ran)."""
    from sim import fleets
    from sim.scenario import load_model_dir

    if not need_model and not Path(model_dir).exists():
        return {s: (None if fleets.factor(s) is not None else int(s)) for s in specs}
    if all(fleets.factor(s) is None for s in specs):
        return {s: int(s) for s in specs}
    return fleets.resolve(list(specs), load_model_dir(model_dir), horizon_s)


def train_jobs(params, model_dir: Path = MODEL_DIR, models: Path = contract.MODELS, live: Path = contract.LIVE,
               fleets: list | None = None, alpha: float | None = None, need_model: bool = True,
               device: str | None = None) -> list[Job]:
    """The train stage's jobs (``params``: its :class:`sim.schema.TrainView`), fleets by ``eval.fleets``
    unless ``fleets`` is given, at the top-level alpha unless ``alpha`` is."""
    ppo = params.ppo.resolved()
    alpha = params.alpha if alpha is None else alpha
    sizes = fleet_sizes(list(fleets or params.eval.fleets), model_dir, params.sim.horizon_s, need_model)
    return [Job("train", m, spec, alpha, s, SCRATCH, config_for(ppo, m, device=device), spec_for(params, m, alpha),
                str(contract.run_dir(models, m, s)), str(contract.run_dir(live, m, s)), params.sim,
                params.ppo.profile, str(contract.work_stem(models, contract.run_dir(models, m, s))),
                model_dir=str(model_dir))
            for spec, m in sizes.items() for s in training_seeds(params.seed, ppo.seeds)]


def sweep_jobs(params, model_dir: Path = MODEL_DIR, need_model: bool = True, device: str | None = None) -> list[Job]:
    """The sweep stage's jobs (``params``: its :class:`sim.schema.SweepView`), the longest first (two
    workers then finish together). An alpha whose policy is the train stage's (``main``) has no job."""
    ppo = params.ppo.resolved()
    sw, spec = ppo.sweep, params.sweep_fleet
    m = fleet_sizes([spec], model_dir, params.sim.horizon_s, need_model)[spec]
    budget = {SCRATCH: sw.iterations, WARM: sw.warm_iterations}
    jobs = []
    for a in sw.alphas:
        kind = start(a, params.alpha, sw.warm_start)
        if kind == MAIN:
            continue
        for s in training_seeds(params.seed, sw.seeds):
            init = str(contract.policy_path(m, s)) if kind == WARM else None
            out = contract.run_dir(sweep_contract.alpha_dir(a), m, s)
            jobs.append(Job("sweep", m, spec, a, s, kind, config_for(ppo, m, budget[kind], device=device),
                            spec_for(params, m, a), str(out), None, params.sim, params.ppo.profile,
                            str(contract.work_stem(sweep_contract.MODELS, out)), init, str(model_dir)))
    jobs.sort(key=lambda j: -j.config.iterations)
    return jobs


def describe(job: Job) -> dict:
    """A job as ``python -m config --resolved`` prints it."""
    out = {"stage": job.stage, "fleet": job.fleet, "fleet_as_written": job.fleet_spec, "alpha": job.alpha,
           "seed": job.seed, "start": job.start, "iterations": job.config.iterations,
           "profile": job.profile, "ppo": dataclasses.asdict(job.config), "env": job.spec.kwargs(), "out": job.out}
    if job.init:
        out["init"] = job.init
    if job.fleet is None:
        # The folders are named by vehicles, not as the fleet is written.
        out["out"] = None
        out.pop("init", None)
        out["note"] = "a relative fleet: its vehicles and folders are known once the demand model exists"
    return out
