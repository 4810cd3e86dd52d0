"""Running every policy at every fleet size on the same test episodes (common random numbers).

Episode e (e = 0 .. ``eval.episodes`` - 1) uses the passengers of seed (``eval.seed``, e) (see
:mod:`sim.arrivals`); they are drawn once and shared by every policy and fleet. Besides these Poisson
test episodes every policy also runs the paper's own test episode (:func:`sim.arrivals.paper_episode`:
the authors' Bernoulli draws with seed 0, 46,377 arrivals on the paper's demand), reported apart.
The (fleet, policy, seed) runs are Ray tasks, ``ray.workers`` at a time (:mod:`sim.fanout`); the
results do not depend on how they are spread.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.arrivals import episode_seed_sequence, paper_episode, sample_episode
from sim.episode import EpisodeResult
from sim.policies import Policy, PolicyConfig
from sim.policies.registry import POLICIES, check_names, make_policy
from sim.runner import run_episodes
from sim.scenario import Scenario

MAX_BATCH = 64  # episodes per core batch (memory: the vehicle ring is R x n per episode)

PolicyFactory = Callable[[Scenario], Policy]


@dataclass(frozen=True)
class Reads:
    """A policy factory and the files its policy reads at a fleet (a learned policy's weights), which a
    task on a cluster gets shipped (:class:`sim.fanout.Files`)."""

    make: PolicyFactory
    files: Callable[[int], list[str]]

    def __call__(self, scenario: Scenario) -> Policy:
        return self.make(scenario)


def task_reads(task) -> list[str]:
    """The files a policy run reads: its factory's, where it names them."""
    return task.factory.files(task.fleet) if isinstance(task.factory, Reads) else []


@dataclass(frozen=True)
class EvalSpec:
    """How the episodes run: which passengers, how long, how often the policies decide."""

    episodes: int
    seed: int
    horizon_s: int
    interval_s: int
    due_intervals: int
    clip: bool = False  # clip an invalid decision instead of raising (sim.invalid_action: clip)
    patience_s: float | None = None

    @classmethod
    def from_params(cls, params, episodes: int | None = None) -> EvalSpec:
        ev, sp = params.eval, params.sim
        return cls(episodes=ev.episodes if episodes is None else episodes, seed=ev.seed, horizon_s=sp.horizon_s,
                   interval_s=sp.rebalance_interval, due_intervals=sp.obs_due_intervals,
                   clip=sp.invalid_action == "clip", patience_s=sp.patience_s)


@dataclass
class Run:
    """The episodes of one policy at one fleet size."""

    fleet: int
    policy: str
    results: list[EpisodeResult]  # the test episodes
    diagnostics: dict
    wall_s: float
    decisions: int
    paper: EpisodeResult | None = None  # the paper's own test episode
    seed: int | None = None  # the training seed of a learned policy (one Run per seed)


def policy_factories(names: list[str], config: PolicyConfig,
                     seeds: list[int] | None = None) -> dict[str, PolicyFactory | dict[int, PolicyFactory]]:
    """Factories for the named policies (a UserError for an unknown name); a learned policy gets
    one factory per training seed in ``seeds`` (``{seed: factory}``)."""
    out: dict = {}
    for name in check_names(names):
        if POLICIES[name].learned and seeds:
            out[name] = {s: _factory(name, dataclasses.replace(config, seed=s)) for s in seeds}
        else:
            out[name] = _factory(name, config)
    return out


def _factory(name: str, config: PolicyConfig) -> PolicyFactory:
    make = lambda sc: make_policy(name, sc, config)  # noqa: E731 (pickled into the tasks with its closure)
    if not POLICIES[name].learned:
        return make
    from sim.policies.ppo import policy_path

    return Reads(make, lambda fleet: [str(policy_path(config.models_dir, fleet, config.seed))])


@dataclass(frozen=True)
class _Task:
    fleet: int
    policy: str
    seed: int | None
    factory: PolicyFactory


def _run_task(task: _Task, shared: tuple) -> Run:
    """One policy at one fleet on every test episode (a Ray task, or a call in this process)."""
    scenario, arrivals, spec, with_paper = shared
    sc = scenario.with_fleet(task.fleet)
    policy = task.factory(sc)
    policy.reset()
    t0 = time.perf_counter()
    results: list[EpisodeResult] = []
    for lo in range(0, len(arrivals), MAX_BATCH):
        results += run_episodes(sc, policy, arrivals[lo : lo + MAX_BATCH], spec.horizon_s, spec.interval_s,
                                due_intervals=spec.due_intervals, clip=spec.clip)
    wall = time.perf_counter() - t0
    decisions = sum(r.decisions for r in results)
    paper = results.pop() if with_paper else None
    return Run(task.fleet, task.policy, results, policy.diagnostics(), wall, decisions, paper, task.seed)


def draw_test_episodes(scenario: Scenario, spec: EvalSpec) -> list:
    """The Poisson test episodes, then the paper's own (the last of the list)."""
    arrivals = [sample_episode(scenario, spec.horizon_s, episode_seed_sequence(spec.seed, e), spec.patience_s)
                for e in range(spec.episodes)]
    arrivals.append(paper_episode(scenario, spec.horizon_s, patience_s=spec.patience_s))
    return arrivals


def evaluate(scenario: Scenario, fleets: list[int], factories: dict, spec: EvalSpec, log=print,
             workers: int = 1, address: str | None = None, arrivals: list | None = None) -> list[Run]:
    """Run every policy at every fleet size on the same test episodes, then the paper's.

    ``factories`` maps a name to a factory, or to ``{training seed: factory}`` for a learned policy
    (one Run per seed). Given ``arrivals`` (the recorded trips replayed, :mod:`sim.replay`), those are
    the episodes, and there is no paper's episode (``Run.paper`` is None).
    """
    from sim import fanout

    replayed = arrivals is not None
    scenario.check_horizon(spec.horizon_s)
    if not replayed:
        arrivals = draw_test_episodes(scenario, spec)
    episodes = len(arrivals) - (0 if replayed else 1)
    tasks = []
    for fleet in fleets:
        for name, factory in factories.items():
            variants = factory.items() if isinstance(factory, dict) else [(None, factory)]
            tasks += [_Task(fleet, name, s, f) for s, f in variants]
    runs = fanout.run(_run_task, tasks, workers=workers, address=address,
                      shared=(scenario, arrivals, spec, not replayed), label=f"policy runs ({len(tasks)})",
                      files=fanout.Files(inputs=task_reads))
    for run in runs:
        results = run.results
        label = run.policy if run.seed is None else f"{run.policy}[{run.seed}]"
        log(f"fleet {run.fleet:>5} {label:<13} {episodes} episodes in {run.wall_s:7.3f} s "
            f"({1e6 * run.wall_s / max(run.decisions, 1):8.1f} us/decision incl. simulation); "
            f"avg wait {np.mean([r.avg_wait_min for r in results]):8.3f} min, "
            f"EVMT {np.mean([r.evmt_miles for r in results]):9.1f} mi")
    return runs
