"""Gymnasium environments for learning a rebalancing policy (the paper's SMDP, Section 3.2).

:class:`RebalanceEnv` (registered as ``sim/Rebalance-v0``) is one episode;
:class:`RebalanceVectorEnv` steps B episodes at once with the batched core and
is what PPO trains on. Both share :class:`Encoding`, which defines:

Observation (float32, length n * (3 + K), K = ``obs_due_intervals``; + 3 with
time bins), at a decision step after matching, in blocks of n (node order of the
scenario):

    [ p_i | v_i | due_i^1 | ... | due_i^K | later_i ] / (m / n)   [ sin c | cos c | t / T ]

p_i passengers waiting, v_i idle vehicles, due_i^k the vehicles (occupied or
empty) reaching node i in decision interval k (steps t+(k-1)Delta+1 ..
t+k Delta), later_i those arriving after that. This replaces the paper's raw
n^2 t_max departure history by what it implies for the next K decisions.
Every count is divided by the fleet's fair share m / n, so a value of 1 means
"one zone's share of the fleet" whatever the fleet size (the blocks v, due
and later sum to n over all nodes); p is not bounded above.

Time of day (only when the demand model has several time bins, so that the
rates change within an episode): three values follow the blocks, unscaled. c is
the clock time of the decision, 2 pi (s_0 + t) / 86,400 with s_0 the first bin's
start in seconds after midnight (sin and cos, so that 23:59 lies next to 00:00),
and t / T the elapsed fraction of the episode's T = ``horizon_s`` steps (the
policy's horizon: where the episode is truncated). With one bin the demand does
not depend on the time and the observation is exactly the blocks.

Action: ``MultiDiscrete([k + 1] * n)``. a_i = 0 keeps node i's vehicles; a_i = c
in 1..k sends floor(dpr * v_i) idle vehicles (dpr = ``dispatch_ratio``, v_i =
max(v_i - p_i, 0) before matching) to Neighbor(i)[c - 1], the c-th nearest
node by travel time. A tiny epsilon (1e-9) guards the floor against binary
rounding (0.29 * 100 must give 29). Every action is feasible. The paper gives
no dpr and calls it tunable; ``sim.dispatch_ratio`` may give one per fleet.
The defaults: 0.5 at 1,000 vehicles lets a node spread its surplus over
successive decisions and keep vehicles for its own next passengers; at 600
vehicles few nodes hold more than one or two idle vehicles, floor(0.5 v)
moves none of a lone one, and 1.0 learns far faster there, while at 1,000
vehicles 0.5 learns faster than 1.0 (the measurements, and what dpr does to
a naive rule through this action space, are in docs/paper.md).

Reward of a decision at step t: the paper's equation,

    r = -(mean over steps t .. t+Delta-1 of sum_i p_i) - alpha * EVMT_t,

where p is the post-matching queue (so the first term is, by Little's law,
the passenger-seconds of waiting in the interval divided by Delta) and EVMT_t
the empty miles sum_ij y_ij d_ij dispatched at t (which is the paper's
sum_i max(v_i - p_i, 0) a_ij t_ij v, with the integer dispatch). Over an
episode the rewards sum to -(total wait seconds) / Delta - alpha * EVMT. The
``reward`` params choose the units of that equation (the authors' environment
measures EVMT in units of the distance matrix's largest row sum and weights
each queue by its zone's arrival share); :mod:`sim.objective` holds both.
The returned reward is ``reward_scale * r`` (default 1: unscaled); ``info``
always carries the unscaled parts.

With impatient passengers (``patience_s``, ``sim.patience_s``: each episode
draws an exponential patience per passenger, see :mod:`sim.core`) riders who
wait too long leave unserved; ``abandon_weight`` w (``reward.abandon_weight``)
then adds -w * (riders who left during the decision's interval) to r, and
``info``/``infos`` carry that count as ``abandoned``.

Episodes last ``horizon_s / rebalance_interval`` decisions (360; a 16-hour day of
hourly bins: 576) and end by truncation, never termination: the SMDP has no
terminal state. With time bins ``horizon_s`` may not exceed the bins' span.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from common.contracts.demand_model import DAY_S
from common.params import PARAMS_FILE, NonNegFloat, StageParams
from sim.arrivals import sample_episode
from sim.core import BatchSim
from sim.objective import Objective
from sim.scenario import Scenario, load_model_dir
from sim.schema import RewardParams, SimParams

ENV_ID = "sim/Rebalance-v0"
TIME_FEATURES = 3  # sin and cos of the clock time, the elapsed fraction (with time bins only)
EPISODE_KEYS = ("avg_wait_min", "total_wait_min", "evmt_miles", "rebalance_trips", "served", "arrivals",
                "weighted_wait_s", "abandoned")
#: The env's settings that the params file supplies when the caller leaves them out (``sim`` keys,
#: ``reward`` keys, and ``alpha``).
SIM_KEYS = ("neighbors", "rebalance_interval", "horizon_s", "obs_due_intervals", "patience_s")
REWARD_KEYS = ("evmt_unit", "queue_weights", "abandon_weight")


class EnvView(StageParams):
    alpha: NonNegFloat
    sim: SimParams
    reward: RewardParams


class _FromParams:
    def __repr__(self) -> str:
        return "FROM_PARAMS"


#: An env setting not given: its value is the params file's.
FROM_PARAMS: Any = _FromParams()


def settings(params: str | Path | None, fleet: int, given: dict) -> dict:
    """The env's settings: ``given``, and for every one left :data:`FROM_PARAMS` the value of the params
    file ``params`` (default ``params.yaml``), so that the env's defaults are the pipeline's."""
    if not any(v is FROM_PARAMS for v in given.values()):
        return dict(given)
    from common.params import load

    view = load(EnvView, PARAMS_FILE if params is None else params)
    source = {"alpha": view.alpha, "dispatch_ratio": view.sim.dispatch_ratio_for(fleet),
              **{k: getattr(view.sim, k) for k in SIM_KEYS}, **{k: getattr(view.reward, k) for k in REWARD_KEYS}}
    return {k: (source[k] if v is FROM_PARAMS else v) for k, v in given.items()}

_EPS = 1e-9


class Encoding:
    """Observation, action and reward of the SMDP for one scenario (see the module docstring).

    ``obs_dim`` is n (3 + K), plus the 3 time-of-day values when the scenario has time bins
    (``time_features``); ``horizon_s`` is the T of their elapsed fraction t / T.
    """

    def __init__(
        self, scenario: Scenario, alpha: float, neighbors: int | str, dispatch_ratio: float, obs_due_intervals: int,
        rebalance_interval: int, evmt_unit: str, queue_weights: str, abandon_weight: float = 0.0, *,
        horizon_s: int,
    ):
        if not 0.0 < dispatch_ratio <= 1.0:
            raise ValueError(f"dispatch_ratio must be in (0, 1], got {dispatch_ratio}")
        if alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        self.scenario = scenario
        self.n = scenario.n
        self.objective = Objective.for_scenario(scenario, alpha, rebalance_interval, evmt_unit, queue_weights,
                                                abandon_weight)
        self.alpha = self.objective.alpha
        self.dpr = float(dispatch_ratio)
        self.k_intervals = int(obs_due_intervals)
        self.nbr = scenario.neighbors(neighbors)
        # dest[i, a]: where action a of node i sends vehicles (a = 0: itself, i.e. nowhere).
        self.dest = np.concatenate([np.arange(self.n)[:, None], self.nbr], axis=1)
        self.scale = max(scenario.fleet / self.n, 1.0)
        self.horizon_s = int(horizon_s)
        self.time_features = TIME_FEATURES if scenario.n_bins > 1 else 0
        self.obs_dim = self.n * (3 + self.k_intervals) + self.time_features
        self.single_observation_space = self._space()
        self.single_action_space = spaces.MultiDiscrete(np.full(self.n, self.nbr.shape[1] + 1, dtype=np.int64))

    def _space(self) -> spaces.Box:
        if not self.time_features:  # the one-bin space: the blocks alone
            return spaces.Box(0.0, np.inf, shape=(self.obs_dim,), dtype=np.float32)
        counts = self.obs_dim - self.time_features
        low = np.concatenate([np.zeros(counts), [-1.0, -1.0, 0.0]]).astype(np.float32)
        high = np.concatenate([np.full(counts, np.inf), [1.0, 1.0, 1.0]]).astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def describe(self) -> str:
        """The observation's layout in words (for errors naming a mismatch)."""
        text = f"{self.n} zones x {3 + self.k_intervals} blocks"
        if self.time_features:
            text += f" + {self.time_features} time-of-day values ({self.scenario.bins_text()})"
        return text

    def time_block(self, t) -> np.ndarray:
        """(B, 3) float32: sin and cos of the clock time of steps ``t``, and t / T (see the module docstring)."""
        t = np.asarray(t, dtype=np.float64)
        angle = 2.0 * np.pi * (self.scenario.day_start_s + t) / DAY_S
        return np.stack([np.sin(angle), np.cos(angle), t / self.horizon_s], axis=1).astype(np.float32)

    def observe(self, sim: BatchSim) -> np.ndarray:
        """(B, obs_dim) observations of the current decision states of a batch."""
        return self.observe_arrays(sim.p, sim.v, sim.due(self.k_intervals), sim.in_transit, sim.t)

    def observe_arrays(self, p, v, due, in_transit, t=None) -> np.ndarray:
        """The same from a :class:`~sim.policies.base.DecisionBatch`'s arrays (due may look further ahead).

        ``t`` (B,), the decision steps, is needed with time bins only.
        """
        p, v, in_transit = np.asarray(p), np.asarray(v), np.asarray(in_transit)
        due = np.asarray(due)[:, : self.k_intervals]
        if due.shape[1] != self.k_intervals:
            raise ValueError(f"need {self.k_intervals} intervals of vehicles due, got {due.shape[1]}")
        later = in_transit - due.sum(axis=1)
        obs = np.concatenate([p, v, due.reshape(len(p), -1), later], axis=1)
        obs = (obs / self.scale).astype(np.float32)
        if not self.time_features:
            return obs
        if t is None:
            raise ValueError("the demand model has time bins: the observation needs the decision steps t")
        return np.concatenate([obs, self.time_block(t)], axis=1)

    def actions_to_y(self, actions: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(B, n) actions and (B, n) idle vehicles -> (B, n, n) y."""
        actions = np.asarray(actions, dtype=np.int64)
        B, n = v.shape
        amount = np.floor(self.dpr * v + _EPS).astype(np.int64)
        amount[actions == 0] = 0
        y = np.zeros((B, n, n), np.int64)
        rows = np.arange(n)[None, :]
        y[np.arange(B)[:, None], rows, self.dest[rows, actions]] = amount
        return y

    def reward_parts(self, sim: BatchSim) -> tuple[np.ndarray, np.ndarray]:
        """(mean queue over the last interval, weighted as the objective says; EVMT of the last decision)."""
        queue = sim.last_weighted_queue_mean if self.objective.weighted else sim.last_queue_mean
        return queue.astype(np.float64), sim.last_evmt.copy()

    def reward(self, queue: np.ndarray, evmt: np.ndarray, abandoned=0) -> np.ndarray:
        return self.objective.reward(queue, evmt, abandoned)


def _scenario(scenario: Scenario | None, model_dir, fleet: int) -> Scenario:
    """The env's network: a scenario or a demand-model directory, exactly one (no built-in demand)."""
    if (scenario is None) == (model_dir is None):
        raise ValueError("give exactly one of scenario= or model_dir= (e.g. model_dir='data/model')")
    if model_dir is not None:
        return load_model_dir(model_dir, fleet=fleet)
    return scenario.with_fleet(fleet)


def _build(env, batch: int, scenario, model_dir, fleet: int, params, reward_scale: float, given: dict) -> None:
    """What both envs hold: the scenario, the encoding, the batched core (``batch`` episodes)."""
    s = settings(params, fleet, given)
    env.scenario = _scenario(scenario, model_dir, fleet)
    env.horizon_s = env.scenario.check_horizon(int(s["horizon_s"]))
    env.enc = Encoding(env.scenario, s["alpha"], s["neighbors"], s["dispatch_ratio"], s["obs_due_intervals"],
                       s["rebalance_interval"], s["evmt_unit"], s["queue_weights"], s["abandon_weight"],
                       horizon_s=env.horizon_s)
    env.patience_s = s["patience_s"]
    env.alpha = env.enc.alpha
    env.reward_scale = float(reward_scale)
    env.sim = BatchSim(env.scenario, batch, env.horizon_s, s["rebalance_interval"],
                       queue_weights=env.enc.objective.queue_weights)


class RebalanceEnv(gym.Env):
    """One episode of the rebalancing SMDP (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario | None = None,
        model_dir: str | None = None,
        fleet: int = 1000,
        alpha: float = FROM_PARAMS,
        neighbors: int | str = FROM_PARAMS,
        dispatch_ratio: float = FROM_PARAMS,
        rebalance_interval: int = FROM_PARAMS,
        horizon_s: int = FROM_PARAMS,
        obs_due_intervals: int = FROM_PARAMS,
        reward_scale: float = 1.0,
        evmt_unit: str = FROM_PARAMS,
        queue_weights: str = FROM_PARAMS,
        patience_s: float | None = FROM_PARAMS,
        abandon_weight: float = FROM_PARAMS,
        params: str | Path | None = None,
    ):
        super().__init__()
        _build(self, 1, scenario, model_dir, fleet, params, reward_scale, dict(
            alpha=alpha, neighbors=neighbors, dispatch_ratio=dispatch_ratio, rebalance_interval=rebalance_interval,
            horizon_s=horizon_s, obs_due_intervals=obs_due_intervals, evmt_unit=evmt_unit,
            queue_weights=queue_weights, patience_s=patience_s, abandon_weight=abandon_weight))
        self.observation_space = self.enc.single_observation_space
        self.action_space = self.enc.single_action_space
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        ss = (options or {}).get("seed_sequence")
        if ss is None:
            ss = np.random.SeedSequence(int(self.np_random.integers(0, 2**63 - 1)))
        self.sim.load(0, sample_episode(self.scenario, self.horizon_s, ss, self.patience_s))
        self._started = True
        return self.enc.observe(self.sim)[0], {"t": int(self.sim.t[0])}

    def step(self, action):
        if not self._started or self.sim.done[0]:
            raise RuntimeError("call reset() before step() (the episode has ended)")
        y = self.enc.actions_to_y(np.asarray(action)[None, :], self.sim.v)
        self.sim.step(y)
        queue, evmt = self.enc.reward_parts(self.sim)
        left = self.sim.last_abandoned
        raw = float(self.enc.reward(queue, evmt, left)[0])
        info = {"t": int(self.sim.t[0]), "queue": float(queue[0]), "evmt": float(evmt[0]),
                "trips": int(self.sim.st.last_trips[0]), "abandoned": int(left[0]), "reward_raw": raw}
        truncated = bool(self.sim.done[0])
        if truncated:
            info["episode_result"] = self.sim.result(0).scalars()
        return self.enc.observe(self.sim)[0], raw * self.reward_scale, False, truncated, info


class RebalanceVectorEnv(VectorEnv):
    """B episodes stepped together by the batched core, auto-reset on the same step.

    ``step(actions)`` with actions (B, n) returns ``(obs, rewards, terminations,
    truncations, infos)``: obs (B, obs_dim) float32, rewards (B,) float32
    (scaled), terminations always False, truncations True at the horizon. When an
    episode ends, its slot is reset at once with a fresh episode and ``obs`` holds
    the new episode's first observation; the observation it ended in is in
    ``infos["final_obs"]``, a dense (B, obs_dim) float32 array (rows of episodes
    that did not end equal ``obs``), with ``infos["_final_obs"]`` the (B,) mask.
    ``infos["episode"]`` (masked by ``infos["_episode"]``) holds, per ended
    episode: ``r`` (unscaled return), ``l`` (decisions), ``avg_wait_min``,
    ``total_wait_min``, ``evmt_miles``, ``rebalance_trips``, ``served``, ``weighted_wait_s``,
    ``arrivals``, ``abandoned``. ``infos["queue"]``/``infos["evmt"]``/``infos["abandoned"]`` are the
    unscaled reward parts.

    Seeds: ``reset(seed=s)`` gives slot b the episodes of
    ``SeedSequence(s).spawn(B)[b]``, one ``spawn(1)`` child per episode, so a run
    is reproducible and no two episodes share passengers.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        scenario: Scenario | None = None,
        model_dir: str | None = None,
        fleet: int = 1000,
        alpha: float = FROM_PARAMS,
        neighbors: int | str = FROM_PARAMS,
        dispatch_ratio: float = FROM_PARAMS,
        rebalance_interval: int = FROM_PARAMS,
        horizon_s: int = FROM_PARAMS,
        obs_due_intervals: int = FROM_PARAMS,
        reward_scale: float = 1.0,
        evmt_unit: str = FROM_PARAMS,
        queue_weights: str = FROM_PARAMS,
        patience_s: float | None = FROM_PARAMS,
        abandon_weight: float = FROM_PARAMS,
        params: str | Path | None = None,
    ):
        self.num_envs = int(num_envs)
        _build(self, self.num_envs, scenario, model_dir, fleet, params, reward_scale, dict(
            alpha=alpha, neighbors=neighbors, dispatch_ratio=dispatch_ratio, rebalance_interval=rebalance_interval,
            horizon_s=horizon_s, obs_due_intervals=obs_due_intervals, evmt_unit=evmt_unit,
            queue_weights=queue_weights, patience_s=patience_s, abandon_weight=abandon_weight))
        self.single_observation_space = self.enc.single_observation_space
        self.single_action_space = self.enc.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._slots: list[np.random.SeedSequence] = []
        self._return = np.zeros(self.num_envs)
        self._length = np.zeros(self.num_envs, np.int64)
        self._started = False

    def _new_episode(self, b: int) -> None:
        ss = self._slots[b].spawn(1)[0]
        self.sim.load(b, sample_episode(self.scenario, self.horizon_s, ss, self.patience_s))
        self._return[b] = 0.0
        self._length[b] = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._slots = np.random.SeedSequence(seed).spawn(self.num_envs)
        for b in range(self.num_envs):
            self._new_episode(b)
        self._started = True
        return self.enc.observe(self.sim), {}

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        self.sim.step(self.enc.actions_to_y(actions, self.sim.v))
        queue, evmt = self.enc.reward_parts(self.sim)
        left = self.sim.last_abandoned.copy()
        raw = self.enc.reward(queue, evmt, left)
        self._return += raw
        self._length += 1
        truncated = self.sim.done.copy()
        obs = self.enc.observe(self.sim)
        infos: dict[str, Any] = {"queue": queue, "evmt": evmt, "abandoned": left}
        if truncated.any():
            infos["final_obs"] = obs.copy()
            infos["_final_obs"] = truncated
            ep = {key: np.zeros(self.num_envs) for key in (
                "r", "l", *EPISODE_KEYS)}
            for b in np.flatnonzero(truncated):
                res = self.sim.result(b)
                ep["r"][b], ep["l"][b] = self._return[b], self._length[b]
                for key in EPISODE_KEYS:
                    ep[key][b] = getattr(res, key)
                self._new_episode(b)
            infos["episode"], infos["_episode"] = ep, truncated
            fresh = self.enc.observe(self.sim)
            obs[truncated] = fresh[truncated]
        rewards = (raw * self.reward_scale).astype(np.float32)
        return obs, rewards, np.zeros(self.num_envs, np.bool_), truncated, infos

    def close_extras(self, **kwargs) -> None:
        pass


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="sim.env:RebalanceEnv")
