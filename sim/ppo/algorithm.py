"""PPO for the rebalancing SMDP (Schulman et al. 2017, the paper's Algorithm 1), CleanRL-style.

The agent (:mod:`sim.ppo.agent`) sees the observation of :class:`sim.env.Encoding` and chooses, for
every node i, one of itself (keep) or its k nearest neighbours; the env sends floor(dpr * spare_i)
vehicles there. The reward per decision is the paper's -sum_i p_i - alpha * EVMT (:mod:`sim.objective`).
One iteration:

1. **Rollout**: ``episodes_per_iteration`` fresh episodes of ``sim.horizon_s``, seeded from the run's
   seed and the iteration number (:func:`iteration_seed`), played together in compiled code by the
   policy (:mod:`sim.ppo.rollout`: no Python between decisions), its draws from uniforms of the same
   seeds, so a run resumed from a checkpoint continues exactly as if it had not stopped.
   Observations are normalised by their running mean and variance, rewards scaled by the deviation
   of the discounted return over about the last ``ppo.reward_memory`` iterations (the rewards span five
   orders of magnitude across the paper's alphas, and a learning policy's fall by one or two:
   :func:`scale_rewards`). The log-probabilities of the actions taken and the values are then
   computed by torch, for the whole batch at once.
2. **Advantages**: generalised advantage estimation with the value of the final observation
   bootstrapped at the horizon: the episode is *truncated* there, not terminated (the SMDP has no
   terminal state), see :func:`gae`.
3. **Update**: ``epochs`` passes of minibatches: the clipped surrogate, a (clipped) value loss, an
   entropy bonus (its weight ``ent_coef``), Adam, global gradient-norm clipping, optional linear
   learning-rate annealing.
4. **Checkpoint** every ``checkpoint_every`` iterations: the greedy policy runs on validation episodes
   beside MaxWeight on the same passengers (:mod:`sim.ppo.validation`); the policy of the lowest
   validation cost is the one kept (``policy.pt``).

A run may start from a trained policy (``init``, a warm start): its weights and observation
normaliser are kept, its optimiser and reward scaling start afresh (the reward's scale changes with
alpha).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from common.contracts import training as contract
from common.errors import UserError
from sim.jit import numba
from sim.ppo import checkpoint, validation
from sim.ppo.agent import RunningMeanStd, make_agent, obs_groups
from sim.ppo.rollout import Player
from sim.ppo.settings import EnvSpec, PPOConfig


# -------------------------------------------------------------------------- GAE
def gae(
    rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray, ended: np.ndarray,
    gamma: float, lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimates and returns for (T, B) rollouts.

    ``next_values[t]`` is V of the state reached after step t: for a step that
    ends an episode by truncation it is V(final observation), the bootstrap;
    ``terminated`` steps bootstrap nothing; ``ended`` (terminated or truncated)
    stops the advantage from flowing across the episode boundary.

        delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t
        A_t     = delta_t + gamma * lam * (1 - ended_t) * A_{t+1}
    """
    T = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1:], np.float64)
    for t in range(T - 1, -1, -1):
        delta = rewards[t] + gamma * (1.0 - terminated[t]) * next_values[t] - values[t]
        last = delta + gamma * lam * (1.0 - ended[t]) * last
        adv[t] = last
    return adv, adv + values


def iteration_seed(seed: int, iteration: int) -> int:
    """Seed of the episodes of one training iteration (independent of the test seeds)."""
    return int(np.random.SeedSequence([seed, 7919, iteration]).generate_state(1)[0])


def iteration_episodes(scenario, spec: EnvSpec, seed: int, iteration: int, batch: int) -> list:
    """The passengers of an iteration's ``batch`` episodes: slot b's are drawn from the b-th child of the
    iteration's seed (as :class:`sim.env.RebalanceVectorEnv` seeds its slots)."""
    from sim.arrivals import sample_episode

    slots = np.random.SeedSequence(iteration_seed(seed, iteration)).spawn(batch)
    return [sample_episode(scenario, spec.horizon_s, s.spawn(1)[0], spec.patience_s) for s in slots]


def iteration_uniforms(seed: int, iteration: int, shape: tuple[int, ...]) -> np.ndarray:
    """The uniforms of an iteration's action draws, from their own seed: nothing to save with a checkpoint."""
    return np.random.default_rng(np.random.SeedSequence([seed, 104_729, iteration])).random(shape)


def scale_rewards(rew: np.ndarray, gamma: float, rms: RunningMeanStd, memory: float = np.inf) -> np.ndarray:
    """Each decision's reward over the running deviation of the discounted return (updated by each step's
    returns in turn, as they come), clipped to [-10, 10].

    ``memory`` caps the statistics' count (in returns): each new step's B returns then weigh at least
    B / (memory + B) of the estimate, so older returns fade exponentially and the deviation follows
    the policy's current scale.
    Without a cap the first iterations' returns are never forgotten: a policy whose costs fall by orders
    of magnitude as it learns goes on dividing its rewards by its random start's deviation.
    """
    out = np.empty_like(rew)
    stats = np.array([float(rms.mean), float(rms.var), float(rms.count)])
    _scale_rewards(rew.astype(np.float64), gamma, np.zeros(rew.shape[1]), out, stats, float(memory))
    rms.mean, rms.var, rms.count = (np.asarray(x) for x in stats)
    return out


@numba.njit(cache=True, nogil=True)
def _scale_rewards(rew, gamma, ret, out, stats, memory):
    """:func:`scale_rewards` in compiled code: ``stats`` (mean, var, count) is RunningMeanStd's state."""
    T, B = rew.shape
    for t in range(T):
        m = 0.0
        for b in range(B):
            ret[b] = ret[b] * gamma + np.float32(rew[t, b])
            m += ret[b]
        m /= B
        v = 0.0
        for b in range(B):
            v += (ret[b] - m) ** 2
        v /= B
        mean, var, count = stats[0], stats[1], stats[2]
        total = count + B
        delta = m - mean
        stats[0] = mean + delta * B / total
        stats[1] = (var * count + v * B + delta * delta * count * B / total) / total
        stats[2] = min(total, memory)
        scale = np.sqrt(stats[1] + 1e-8)
        for b in range(B):
            out[t, b] = min(max(np.float32(rew[t, b]) / scale, -10.0), 10.0)


# ------------------------------------------------------------------- the run
@dataclass
class State:
    """A run's counters and its logged history (every iteration's row), saved with each checkpoint so
    that a resumed run, or one rerun after it finished, rewrites its whole training log. No wall time:
    the checkpoint reproduces byte for byte (the clock is :class:`common.contracts.training.Clock`)."""

    iteration: int = 0
    best_cost: float | None = None
    best_iteration: int | None = None
    first_beat_iteration: int | None = None
    decisions: int = 0
    history: list[dict] = field(default_factory=list)

    def as_dict(self) -> dict:
        return dict(self.__dict__)

    @classmethod
    def from_json(cls, text: str) -> State:
        """The state a checkpoint saved; the wall times that checkpoints written before the clock was kept
        apart carry are dropped, so that those runs still resume."""
        saved = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        state = cls(**{k: v for k, v in saved.items() if k in known})
        state.history = [{k: v for k, v in row.items() if k not in LEGACY_CLOCK} for row in state.history]
        return state


LEGACY_CLOCK = ("elapsed_s", "decisions_per_s")  # the wall times the history rows held before


def _log_row(live, row: dict) -> None:
    """One iteration's row into dvclive: the history files and the summary, as ``Live.next_step`` writes them.

    Not ``next_step`` itself: it also builds Studio's payload every step, with or without Studio, by reading
    the params file and every history file back, a cost that grows with the iterations logged."""
    from dvclive.vscode import mark_dvclive_step_completed

    for k, v in row.items():
        live.log_metric(k, v)
    live.step = live.step  # the first row sets step 0, which the summary then records, as next_step does
    live.make_summary()
    mark_dvclive_step_completed(live.step)  # what DVC's VS Code extension watches, as next_step does
    live.step += 1


class Run:
    """One training run's networks, optimiser, normalisers and state (built by :func:`train`)."""

    def __init__(self, scenario, spec: EnvSpec, config: PPOConfig, seed: int, init: Path | None, baseline_policy):
        from sim.env import Encoding

        self.scenario, self.spec, self.config, self.seed = scenario, spec, config, seed
        enc = self.enc = Encoding(scenario, spec.alpha, spec.neighbors, spec.dispatch_ratio, spec.obs_due_intervals,
                                  spec.rebalance_interval, spec.evmt_unit, spec.queue_weights, spec.abandon_weight,
                                  horizon_s=spec.horizon_s)
        self.n, self.choices = enc.n, int(enc.single_action_space.nvec[0])
        self.T, self.B = spec.horizon_s // spec.rebalance_interval, config.episodes_per_iteration
        self.player = Player(enc, self.B)
        self.val_player = Player(enc, config.validation_episodes)
        init_blob, init_record = checkpoint.load_init(Path(init), scenario) if init is not None else (None, None)
        self.settings, self.digest = checkpoint.run_settings(scenario, spec, config, seed, init_record)

        torch.manual_seed(seed)
        self.agent = make_agent(config.architecture, enc, config.hidden, config.layers, config.zone_hidden,
                                config.zone_embed)
        # The rollouts (one small batch per decision) run on the CPU copy ``agent``; the gradient steps on
        # ``learner``, the same network on config.device (itself on the CPU), synced after each update.
        self.device = torch.device(config.device)
        self.learner = self.agent if self.device.type == "cpu" else copy.deepcopy(self.agent).to(self.device)
        # fused: one kernel per step for all the tensors, the fastest of torch's Adams on the CPU.
        self.opt = torch.optim.Adam(self.learner.parameters(), lr=config.lr, eps=1e-5, fused=True)
        self.gen = torch.Generator().manual_seed(seed)
        self.obs_rms = RunningMeanStd((enc.obs_dim,), obs_groups(config.architecture, enc)) if config.norm_obs else None
        self.ret_rms = RunningMeanStd(()) if config.norm_reward else None
        self.val_arrivals = validation.arrivals(scenario, spec, config.validation_episodes, config.validation_seed)
        self.baseline = validation.score(scenario, baseline_policy, self.val_arrivals, spec)
        self.state = State()
        self.wall_s = 0.0  # the last iteration's wall seconds (kept out of the state: it differs run to run)
        if init_blob is not None:
            self._start_from(init, init_blob)

    def _start_from(self, init: Path, blob: dict) -> None:
        try:
            self.agent.load_state_dict(blob["agent"])
        except RuntimeError as exc:
            raise UserError(f"{init}: its network does not match this run's (hidden {self.config.hidden}, "
                            f"layers {self.config.layers}, {self.enc.obs_dim} observations, {self.n} x "
                            f"{self.choices} actions)") from exc
        self.learner.load_state_dict(blob["agent"])
        if self.obs_rms is not None and blob["obs_rms"]:
            self.obs_rms.load(blob["obs_rms"])

    # ---------------------------------------------------------------- files
    def snapshot(self) -> dict:
        return {"digest": self.digest, "agent": self.agent.state_dict(), "optimizer": self.opt.state_dict(),
                "generator": self.gen.get_state(), "obs_rms": self.obs_rms.state() if self.obs_rms else {},
                "ret_rms": self.ret_rms.state() if self.ret_rms else {}, "state": json.dumps(self.state.as_dict())}

    def resume(self, path: Path, log) -> None:
        """Continue from the checkpoint at ``path`` if it has this run's settings."""
        if not path.exists():
            return
        ckpt = checkpoint.load(path)
        if ckpt.get("digest") != self.digest:
            log(f"{path} has other settings: starting afresh")
            return
        self.agent.load_state_dict(ckpt["agent"])
        self.learner.load_state_dict(ckpt["agent"])
        self.opt.load_state_dict(ckpt["optimizer"])
        self.gen.set_state(ckpt["generator"])
        if self.obs_rms is not None:
            self.obs_rms.load(ckpt["obs_rms"])
        if self.ret_rms is not None:
            self.ret_rms.load(ckpt["ret_rms"])
        self.state = State.from_json(ckpt["state"])
        log(f"resuming from {path} at iteration {self.state.iteration}")

    def validate(self) -> dict:
        """The greedy policy on the validation episodes, played in compiled code."""
        self.val_player.play(self.val_arrivals, self.agent, self.obs_rms, None, learn=False, greedy=True)
        sim = self.val_player.sim
        return validation.score_results(self.scenario, [sim.result(b) for b in range(sim.batch_size)], self.spec)

    # ------------------------------------------------------------ one iteration
    def rollout(self) -> tuple[dict, dict]:
        """The iteration's transitions (T x B) and the episodes' statistics."""
        cfg, T, B, it = self.config, self.T, self.B, self.state.iteration
        arrivals = iteration_episodes(self.scenario, self.spec, self.seed, it, B)
        u = iteration_uniforms(self.seed, it, (T, B, self.n))
        played = self.player.play(arrivals, self.agent, self.obs_rms, u, learn=True)
        raw = self.enc.reward(played.queue, played.evmt, played.left)  # (T, B), unscaled
        rew = raw.astype(np.float32)
        if self.ret_rms is not None:
            memory = np.inf if cfg.reward_memory is None else cfg.reward_memory * T * B
            rew = scale_rewards(rew, cfg.gamma, self.ret_rms, memory)
        sim = self.player.sim
        results = [sim.result(b) for b in range(B)]
        ep_info = {"r": raw.sum(axis=0), "avg_wait_min": [r.avg_wait_min for r in results],
                   "evmt_miles": [r.evmt_miles for r in results], "rebalance_trips": [r.rebalance_trips for r in results]}
        if played.value is not None:  # the compiled actor gave the values with the actions
            val, last_v = played.value, played.final_value
        else:  # the mlp's value network: the whole batch at once, not one pass per decision
            with torch.no_grad():
                val = self.agent.value(torch.from_numpy(played.obs.reshape(T * B, -1))).numpy().reshape(T, B)
                last_v = self.agent.value(torch.from_numpy(played.final_obs)).numpy()
        batch = {"obs": played.obs, "act": played.actions, "logp": played.logp.astype(np.float32), "val": val,
                 "rew": rew, "last_v": last_v}
        return batch, ep_info

    def advantages(self, batch: dict) -> tuple[np.ndarray, np.ndarray]:
        T, B = self.T, self.B
        next_values = np.concatenate([batch["val"][1:], batch["last_v"][None]], axis=0)
        ended = np.zeros((T, B), np.float32)
        ended[-1] = 1.0  # every episode is truncated at the horizon
        return gae(batch["rew"], batch["val"], next_values, np.zeros((T, B)), ended, self.config.gamma,
                   self.config.gae_lambda)

    def update(self, batch: dict, adv: np.ndarray, returns: np.ndarray) -> dict:
        """The clipped-surrogate epochs; the mean of each loss statistic."""
        cfg, T, B, device, learner = self.config, self.T, self.B, self.device, self.learner
        with torch.no_grad():  # what the networks take, computed once for the whole batch
            b_x = learner.prepare(torch.from_numpy(batch["obs"].reshape(T * B, -1)).to(device))
        b_act = torch.from_numpy(batch["act"].reshape(T * B, self.n)).to(device)
        b_logp = torch.from_numpy(batch["logp"].reshape(-1)).to(device)
        b_adv = torch.from_numpy(adv.reshape(-1).astype(np.float32)).to(device)
        b_ret = torch.from_numpy(returns.reshape(-1).astype(np.float32)).to(device)
        b_val = torch.from_numpy(batch["val"].reshape(-1)).to(device)
        stats: dict[str, list[float]] = {"policy_loss": [], "value_loss": [], "entropy": [], "approx_kl": [],
                                         "clipfrac": []}
        for _ in range(cfg.epochs):
            # The epoch's shuffle applied once, so that each minibatch is a slice (the same rows in the same order);
            # index_select copies whole rows, several times faster than indexing for the zone inputs (T B, n, D).
            perm = torch.randperm(T * B, generator=self.gen).to(device)
            e_x, e_act, e_logp, e_adv, e_ret, e_val = (t.index_select(0, perm)
                                                       for t in (b_x, b_act, b_logp, b_adv, b_ret, b_val))
            for lo in range(0, T * B, cfg.minibatch):
                mb = slice(lo, lo + cfg.minibatch)
                new_logp, entropy, new_v = learner.evaluate(e_x[mb], e_act[mb], entropy_grad=cfg.ent_coef != 0)
                log_ratio = new_logp - e_logp[mb]
                ratio = log_ratio.exp()
                mb_adv = e_adv[mb]
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(-mb_adv * ratio, -mb_adv * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
                old_v, ret = e_val[mb], e_ret[mb]
                if cfg.clip_value:
                    v_clipped = old_v + (new_v - old_v).clamp(-cfg.clip_coef, cfg.clip_coef)
                    v_loss = 0.5 * torch.max((new_v - ret) ** 2, (v_clipped - ret) ** 2).mean()
                else:
                    v_loss = 0.5 * ((new_v - ret) ** 2).mean()
                ent = entropy.mean()
                loss = pg_loss - cfg.ent_coef * ent + cfg.vf_coef * v_loss
                self.opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(learner.parameters(), cfg.max_grad_norm)
                self.opt.step()
                with torch.no_grad():
                    stats["approx_kl"].append(float(((ratio - 1) - log_ratio).mean()))
                    stats["clipfrac"].append(float(((ratio - 1.0).abs() > cfg.clip_coef).float().mean()))
                stats["policy_loss"].append(pg_loss.item())
                stats["value_loss"].append(v_loss.item())
                stats["entropy"].append(ent.item())
        if learner is not self.agent:
            self.agent.load_state_dict(learner.state_dict())  # the next rollouts act with the updated weights
        return {k: float(np.mean(v)) for k, v in stats.items()}

    def iterate(self) -> dict:
        """One iteration (rollout, advantages, update); its logged row."""
        if self.config.anneal_lr:
            for g in self.opt.param_groups:
                g["lr"] = self.config.lr * (1.0 - self.state.iteration / self.config.iterations)
        t0 = time.perf_counter()
        batch, ep_info = self.rollout()
        adv, returns = self.advantages(batch)
        row = self.update(batch, adv, returns)
        self.wall_s = time.perf_counter() - t0
        self.state.iteration += 1
        self.state.decisions += self.T * self.B
        row.update({
            "episode_reward": float(np.mean(ep_info["r"])),
            "avg_wait_min": float(np.mean(ep_info["avg_wait_min"])),
            "evmt_miles": float(np.mean(ep_info["evmt_miles"])),
            "rebalance_trips": float(np.mean(ep_info["rebalance_trips"])),
        })
        self.state.history.append(row)  # before the checkpoint saves it (with the validation added)
        return row

    def checkpoint_due(self) -> bool:
        it = self.state.iteration
        return it % self.config.checkpoint_every == 0 or it == self.config.iterations

    def keep_if_best(self, row: dict, files: contract.RunFiles) -> None:
        """Validate; keep the policy if its cost is the lowest yet; save the resumable checkpoint."""
        st = self.state
        val = self.validate()
        beats = validation.beats(val, self.baseline)
        row.update({"val_avg_wait_min": val["avg_wait_min"], "val_evmt_miles": val["evmt_miles"],
                    "val_cost": val["cost"], "val_beats_maxweight": float(beats)})
        if beats and st.first_beat_iteration is None:
            st.first_beat_iteration = st.iteration
        if st.best_cost is None or val["cost"] < st.best_cost:
            st.best_cost, st.best_iteration = val["cost"], st.iteration
            checkpoint.save(files.policy, checkpoint.policy_blob(self.digest, self.settings, self.agent, self.obs_rms,
                                                                 st.iteration, val))
        checkpoint.save(files.checkpoint, self.snapshot())


def train(
    scenario, spec: EnvSpec, config: PPOConfig, out_dir: Path, seed: int, *, baseline_policy,
    init: Path | None = None, live=None, log=print, stop_after: int | None = None, clock: Path | None = None,
) -> dict:
    """Train one policy into ``out_dir`` (:mod:`common.contracts.training`); resume from its
    ``checkpoint.pt`` when its settings match.

    ``baseline_policy``: what validation compares against (MaxWeight). ``init``: a trained
    ``policy.pt`` to start from (module docstring). Writes ``policy.pt``, ``checkpoint.pt`` and, when
    the run is complete, ``summary.json``, all the same bytes for the same inputs; each iteration's wall
    time goes to ``clock`` (:class:`common.contracts.training.Clock`), where given. ``stop_after`` ends
    the call after that many iterations (tests use it to simulate a kill). Returns the summary, with
    ``clock``: the run's training seconds and those until it first beat MaxWeight (None where unknown).
    """
    torch.set_num_threads(1)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = contract.RunFiles(out_dir)
    run = Run(scenario, spec, config, seed, init, baseline_policy)
    run.resume(files.checkpoint, log)
    if live is not None:
        for row in run.state.history:  # iterations after the checkpoint are redone, and logged then
            _log_row(live, row)
    timer = contract.Clock(clock, run.state.iteration, log) if clock is not None else None
    ran = 0
    if run.state.iteration < config.iterations:
        log(f"[{scenario.fleet}] iteration {run.state.iteration + 1}: compiling the rollout, or loading it from "
            "numba's cache (about a minute in a fresh clone, seconds after)")
    while run.state.iteration < config.iterations and (stop_after is None or ran < stop_after):
        row = run.iterate()
        rate = run.T * run.B / run.wall_s if run.wall_s > 0 else float("nan")
        if timer is not None:
            timer.add(run.state.iteration, run.wall_s, run.T * run.B)
        if run.checkpoint_due():
            run.keep_if_best(row, files)
        if live is not None:
            _log_row(live, row)
        log(progress_line(scenario.fleet, run.state.iteration, config.iterations, row, run.baseline, rate))
        ran += 1
    finished = run.state.iteration >= config.iterations
    state = run.state.as_dict()
    summary = {"state": {k: state[k] for k in contract.STATE_KEYS}, "baseline": run.baseline, "digest": run.digest,
               "finished": finished}
    if finished:
        contract.write_summary(files.summary, state, run.baseline, run.digest, True)
    summary["clock"] = {"elapsed_s": timer.elapsed(run.state.iteration) if timer else None,
                        "first_beat_s": timer.elapsed(run.state.first_beat_iteration) if timer else None}
    return summary


def progress_line(fleet: int, iteration: int, iterations: int, row: dict, baseline: dict, rate: float) -> str:
    line = (f"[{fleet}] it {iteration:>4}/{iterations} reward {row['episode_reward']:11.1f} wait "
            f"{row['avg_wait_min']:7.3f} min EVMT {row['evmt_miles']:8.1f} mi  {rate:6.0f} dec/s")
    if "val_cost" in row:
        line += (f"  val wait {row['val_avg_wait_min']:.3f} EVMT {row['val_evmt_miles']:.0f}"
                 f" (MaxWeight {baseline['avg_wait_min']:.3f}, {baseline['evmt_miles']:.0f})")
    return line
