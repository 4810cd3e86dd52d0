"""Stage ``train``: the PPO policies of every fleet and training seed (``python -m sim.train``).

The jobs are :func:`sim.ppo.jobs.train_jobs`'s (``python -m config --resolved`` lists them): for
every fleet of ``eval.fleets`` and seed ``seed``, ``seed + 1``, ... (``ppo.seeds`` of them), one
policy at the top-level ``alpha`` into ``models/ppo/fleet_<m>/seed_<s>/`` with its training log in
``dvclive/train/fleet_<m>/seed_<s>/`` (:mod:`common.contracts.training`), and the table of the validation
curves against wall time that ``dvc plots`` draws (:data:`common.contracts.curves.CLOCK_TABLE`). The algorithm is
:mod:`sim.ppo.algorithm`. The jobs are Ray tasks, ``ray.workers`` at a time (:mod:`sim.fanout`);
a killed run, or a task whose worker died, resumes from its last checkpoint.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from common.contracts import training as contract
from common.errors import run_main
from common.params import PARAMS_FILE, load
from common.paths import MODEL_DIR
from sim.ppo.jobs import Job, train_jobs
from sim.schema import TrainView


def _setup(job: Job):
    """The scenario of a job, with everything it needs checked (raises UserError): the horizon, k, a
    warm start's policy."""
    from sim.env import Encoding
    from sim.ppo.checkpoint import load_init
    from sim.scenario import load_model_dir

    spec = job.spec
    scenario = load_model_dir(job.model_dir, fleet=job.fleet)
    scenario.check_horizon(spec.horizon_s)  # a horizon beyond a multi-bin model's span fails here
    # Builds the observation, action and neighbour tables: a k beyond this model's zones fails here.
    Encoding(scenario, spec.alpha, spec.neighbors, spec.dispatch_ratio, spec.obs_due_intervals,
             spec.rebalance_interval, spec.evmt_unit, spec.queue_weights, horizon_s=spec.horizon_s)
    if job.init:
        load_init(Path(job.init), scenario)
    return scenario


def check_jobs(jobs: list[Job]) -> list:
    """Everything the runs need, checked before any output is touched: model, k, writable folders; the
    jobs' scenarios, for the memory check."""
    from common.outputs import prepare_outputs

    scenarios = []
    for job in jobs:
        scenarios.append(_setup(job))
        prepare_outputs(job.out)
        if job.live:
            prepare_outputs(job.live)
    return scenarios


def work_dir(job: Job, digest: str) -> Path:
    """Where a run of new settings trains until it has finished, keyed by the settings' digest, so that a
    killed run resumes there and the previous run's files stay whole: in the work area outside the stage's
    outputs (``job.work``, :func:`common.contracts.training.work_stem`)."""
    stem = Path(job.work)
    return stem.with_name(f"{stem.name}.run-{digest}")


def _trained_here(out: Path, digest: str) -> bool:
    """Whether ``out`` already holds a run of these settings (finished or not: it resumes in place)."""
    from common.errors import UserError
    from sim.ppo.checkpoint import settings_digest

    config = out / contract.CONFIG
    try:
        return config.is_file() and settings_digest(contract.read_config(config)) == digest
    except UserError:  # settings of another layout: not these, and replaced when this run finishes
        return False


def train_one(job: Job, _shared=None) -> dict:
    """Train one job in this process (a Ray task, or a call), logging with DVCLive when it has a log.

    A run whose folder holds the same settings resumes there (a finished one trains nothing). A run of
    new settings trains in :func:`work_dir`; the folder and the log are replaced together, as one set
    (:func:`common.outputs.atomic_outputs`), only when it has finished: a run that fails or is killed
    leaves the previous policy, checkpoint, settings, summary and log as they were, and its next start
    resumes from the work folder's checkpoint. A resumed run rewrites the log from the checkpoint's history.
    """
    import contextlib

    from common.outputs import atomic_outputs, move_into
    from sim.policies import PolicyConfig
    from sim.policies.maxweight import MaxWeight
    from sim.ppo.algorithm import train
    from sim.ppo.checkpoint import load_init, run_settings

    scenario = _setup(job)
    out = Path(job.out)
    init = load_init(Path(job.init), scenario)[1] if job.init else None
    settings, digest = run_settings(scenario, job.spec, job.config, job.seed, init)
    in_place = _trained_here(out, digest)
    fresh = work_dir(job, digest)
    work = out if in_place else fresh
    work.mkdir(parents=True, exist_ok=True)
    contract.write_config(work / contract.CONFIG, settings)
    t0 = time.perf_counter()
    baseline = MaxWeight(scenario, PolicyConfig(sim=job.sim))

    def run(live) -> dict:
        return train(scenario, job.spec, job.config, work, job.seed, baseline_policy=baseline,
                     init=Path(job.init) if job.init else None, live=live,
                     log=lambda m: print(f"{job.tag}: {m}", file=sys.stderr, flush=True),
                     clock=contract.clock_file(job.work, digest))

    targets = ([job.live] if job.live else []) + ([] if in_place else [out])
    # The set's temporaries (the log grows in one for the whole run) lie in the work area too.
    scratch = fresh.parent
    with (atomic_outputs(*targets, scratch=scratch) if targets else contextlib.nullcontext([])) as temps:
        live = None
        if job.live:
            from dvclive import Live

            live = Live(str(temps[0]), resume=False, dvcyaml=None, save_dvc_exp=False, report=None)
            live.log_params({"profile": job.profile, **settings["config"], **settings["spec"], "seed": job.seed,
                             "fleet": scenario.fleet})
        summary = run(live)
        if live is not None:
            live.end()
        if not in_place:
            move_into(work, temps[-1])
    forget_abandoned(job, keep={contract.clock_file(job.work, digest)})
    summary["wall_s"] = time.perf_counter() - t0
    summary["job"] = {"fleet": job.fleet, "alpha": job.alpha, "seed": job.seed}
    return summary


def check_batch_memory(jobs: list[Job], scenarios: list, workers: int) -> None:
    """Refuse, in one line, training runs that ``workers`` at once could not hold: each keeps an iteration's
    ``ppo.episodes_per_iteration`` episodes and its validation's in memory, with their recorded decisions.
    ``scenarios``: the jobs' own, from :func:`check_jobs` (loading a model again costs seconds)."""
    from common.machine import check_memory
    from sim.core import episode_bytes

    def need(job: Job, scenario) -> int:
        spec, cfg = job.spec, job.config
        decisions = -(-spec.horizon_s // spec.rebalance_interval)
        # per episode of the rollout: the observations (float32) and actions (int64) of each decision
        recorded = decisions * (scenario.n * (3 + spec.obs_due_intervals) * 4 + scenario.n * 8)
        per = episode_bytes(scenario, spec.horizon_s, spec.rebalance_interval)
        return cfg.episodes_per_iteration * (per + recorded) + cfg.validation_episodes * per

    if not jobs:
        return
    at_once = min(max(1, workers), len(jobs))
    biggest, scenario = max(zip(jobs, scenarios),
                            key=lambda js: js[0].config.episodes_per_iteration + js[0].config.validation_episodes)
    check_memory(need(biggest, scenario) * at_once,
                 f"ppo.episodes_per_iteration = {biggest.config.episodes_per_iteration} episodes of sim.horizon_s = "
                 f"{biggest.spec.horizon_s} s per iteration, {at_once} training runs at once (ray.workers)",
                 "lower ppo.episodes_per_iteration, ray.workers or sim.horizon_s")


def _work_glob(job: Job, kind: str) -> str:
    """The work area's entries of a job's runs of any settings: ``run`` (their folders), ``clock`` (their clocks)."""
    stem = Path(job.work)
    return str(stem.parent / f"{stem.name}.{kind}-*")


def forget_abandoned(job: Job, keep: set[Path]) -> None:
    """Remove the work area's partial runs of this seed and its clocks other than ``keep``: once a run has
    landed, those of settings since abandoned can never be swapped in, nor their clocks read."""
    import glob
    import shutil

    for stale in glob.glob(_work_glob(job, "run")):
        shutil.rmtree(stale, ignore_errors=True)
    for stale in map(Path, glob.glob(_work_glob(job, "clock"))):
        if stale not in keep:
            stale.unlink(missing_ok=True)


def land(job: Job, files: dict[str, bytes]) -> None:
    """Write what a job's task returned from a cluster's node into the workspace, as :func:`train_one`
    leaves it: the run's folder and its log replaced as one set, its clock beside the work area's
    folders, the work area's other entries of this seed (runs and clocks of settings abandoned) gone."""
    from common.outputs import atomic_outputs

    targets = [Path(job.out)] + ([Path(job.live)] if job.live else [])
    stem = Path(job.work)
    with atomic_outputs(*targets, scratch=stem.parent) as temps:
        for target, temp in zip(targets, temps):
            temp.mkdir(parents=True)
            for rel, data in files.items():
                if Path(rel).is_relative_to(target):
                    dest = temp / Path(rel).relative_to(target)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    dest.write_bytes(data)
    clocks = {Path(rel): data for rel, data in files.items() if Path(rel).match(_work_glob(job, "clock"))}
    forget_abandoned(job, keep=set(clocks))
    for path, data in clocks.items():
        tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
        tmp.write_bytes(data)
        os.replace(tmp, path)


def task_files():
    """What a training task reads (the demand model, a warm start's policy, the run's folder and its work
    area's runs and clocks, to resume) and writes (the run's folder, its log, its clock), for a cluster
    (:class:`sim.fanout.Files`)."""
    from sim.fanout import Files

    return Files(
        inputs=lambda job: [job.model_dir, *([job.init] if job.init else []), job.out, _work_glob(job, "run"),
                            _work_glob(job, "clock")],
        outputs=lambda job: [job.out, *([job.live] if job.live else []), _work_glob(job, "clock")],
        land=land)


def run_jobs(jobs: list[Job], ray_params) -> list[dict]:
    """Check every job, then train them as Ray tasks (``ray_params``: the ``ray`` section)."""
    from sim import fanout

    check_batch_memory(jobs, check_jobs(jobs), ray_params.workers)
    return fanout.run(train_one, jobs, workers=ray_params.workers, address=ray_params.address,
                      label=f"training runs ({len(jobs)})", files=task_files())


def report(summaries: list[dict]) -> None:
    for s in summaries:
        st, clock = s["state"], s["clock"]
        took = "" if clock["elapsed_s"] is None else \
            f" in {clock['elapsed_s']:.0f} s ({st['decisions'] / max(clock['elapsed_s'], 1e-9):.0f} decisions/s)"
        beat = "never beat MaxWeight on validation" if st["first_beat_iteration"] is None else \
            f"first beat MaxWeight on validation at iteration {st['first_beat_iteration']}" + \
            ("" if clock["first_beat_s"] is None else f", after {clock['first_beat_s']:.0f} s of training")
        print(f"fleet {s['job']['fleet']}, seed {s['job']['seed']}: {st['iteration']} iterations, "
              f"{st['decisions']:,} decisions{took}; kept iteration {st['best_iteration']}; {beat}", file=sys.stderr)


def write_clock_table(jobs: list[Job], path: Path) -> None:
    """The validation curves of ``jobs`` against their training's wall time, for ``dvc plots``
    (:data:`common.contracts.curves.CLOCK_TABLE`), from each run's log and clock record. A log, not an
    output: it differs run to run, so DVC does not track it and git ignores it."""
    from common.contracts import curves
    from common.errors import UserError
    from sim.ppo.checkpoint import settings_digest

    runs: dict[int, dict[int, dict]] = {}
    baselines: dict[int, dict | None] = {}
    for job in jobs:
        files = contract.RunFiles(Path(job.out))
        if not job.live or not files.config.is_file():
            continue
        record = contract.clock_file(job.work, settings_digest(contract.read_config(files.config)))
        try:
            clock = contract.read_clock(record)
        except UserError as exc:  # a log: the stage's outputs are written, the chart lacks this run's times
            print(f"{exc}; its run has no wall times in {path}", file=sys.stderr)
            clock = {}
        run_curves = contract.read_curves(Path(job.live))
        steps = run_curves.get("val_avg_wait_min", ([], []))[0]
        known = [(s, contract.elapsed(clock, s + 1)) for s in steps]
        run_curves["elapsed_s"] = ([s for s, t in known if t is not None], [t for _, t in known if t is not None])
        runs.setdefault(job.fleet, {})[job.seed] = run_curves
        summary = contract.read_summary(files.summary)
        baselines[job.fleet] = summary["baseline"] if summary else None
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(curves.clock_table(runs, baselines))


def prune(jobs: list[Job], roots: list[Path]) -> list[Path]:
    """Remove the runs under ``roots`` (the policies' and the logs' folders) that are none of ``jobs``: the
    stage's outputs are then its jobs' runs only, whatever ran before (fewer seeds, other fleets), as
    they are in a fresh clone. Called once every job has finished; returns what it removed."""
    import shutil

    keep = {Path(p) for j in jobs for p in (j.out, j.live) if p}
    gone = []
    for root in roots:
        for run in sorted(Path(root).glob("fleet_*/seed_*")):
            if run not in keep:
                shutil.rmtree(run)
                gone.append(run)
        for fleet in sorted(Path(root).glob("fleet_*")):
            if fleet.is_dir() and not any(fleet.iterdir()):
                fleet.rmdir()
    return gone


def main(argv: list[str] | None = None) -> None:
    from sim import fleets as fleets_mod

    ap = argparse.ArgumentParser(prog="python -m sim.train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", type=Path, default=PARAMS_FILE)
    ap.add_argument("--model-dir", type=Path, default=MODEL_DIR)
    ap.add_argument("--out", type=Path, default=contract.MODELS)
    ap.add_argument("--live-dir", type=Path, default=contract.LIVE)
    ap.add_argument("--fleets", type=fleets_mod.arg, nargs="*", default=None,
                    help="default: eval.fleets (vehicles, or e.g. 1.25x: times the fluid bound)")
    ap.add_argument("--alpha", type=float, default=None, help="default: the top-level alpha")
    args = ap.parse_args(argv)
    params = load(TrainView, args.params)
    jobs = train_jobs(params, args.model_dir, args.out, args.live_dir, fleets=args.fleets, alpha=args.alpha)
    report(run_jobs(jobs, params.ray))
    for run in prune(jobs, [args.out, args.live_dir]):
        print(f"removed {run}: no run of this stage's settings (ppo.seeds, eval.fleets)", file=sys.stderr)
    if args.out == contract.MODELS:
        from common.contracts.curves import CLOCK_TABLE

        write_clock_table(jobs, CLOCK_TABLE)


if __name__ == "__main__":
    run_main(main)
