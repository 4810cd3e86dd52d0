"""Schemas of the params sections the simulator stages own (sim, reward, eval, ppo, ray), and each
simulator stage's view of the file (:class:`common.params.StageParams`: the sections it reads).

The values are in ``params.yaml`` only: no field here has a default. ``ppo.profile`` names one of
``ppo.profiles``, a set of values that replace the keys it lists (:meth:`PPOParams.resolved`);
``python -m config --resolved`` prints every training job with the settings it will run with.
:mod:`config` composes these sections with the other packages' into the schema of the whole file.
"""

from __future__ import annotations

import re
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, ValidationError, field_validator, model_validator

from common.params import NonNegFloat, PosFloat, PosInt, Section, Seed, StageParams

Ratio = Annotated[float, Field(gt=0, le=1)]
RELATIVE_FLEET = r"^\d+(\.\d+)?x$"
#: The most vehicles a fleet may have, far above any network's need (sim/fleets.py holds relative sizes to it).
MAX_FLEET = 1_000_000
#: Why: a decision's work and memory grow with the fleet, not only with the network.
FLEET_CAP_REASON = (f"at most {MAX_FLEET:,} vehicles: a decision may move every idle vehicle one at a time "
                    "(BackPressure keeps a row for each), so its time and memory grow with the fleet; the paper's "
                    "20 zones need about 530")


def _positive_factor(spec: str) -> str:
    if float(spec[:-1]) <= 0:
        raise ValueError(f"expected a relative fleet above 0x, got {spec!r}")
    return spec


def _fleet_cap(vehicles: int) -> int:
    if vehicles > MAX_FLEET:
        raise ValueError(FLEET_CAP_REASON)
    return vehicles


# A fleet size: vehicles, or "<f>x", f > 0 times the fluid bound of the demand model (sim/fleets.py).
Fleet = Annotated[int, Field(ge=1), AfterValidator(_fleet_cap)] | \
    Annotated[str, Field(pattern=RELATIVE_FLEET), AfterValidator(_positive_factor)]
# sim.neighbors' capped form, "min(K, n-1)" (sim.scenario.Scenario.neighbor_count reads it).
NEIGHBORS_CAPPED = r"^min\(\s*[1-9]\d*\s*,\s*n\s*-\s*1\s*\)$"
DEFAULT = "default"


def vehicle_keys(v: object) -> object:
    """A per-fleet mapping with its quoted numbers of vehicles as numbers (params.yaml quotes every key of
    a mapping that also has the text key "default", which DVC needs); any other text key is an error."""
    if not isinstance(v, dict):
        return v
    out = {}
    for k, r in v.items():
        if isinstance(k, str) and k.isdigit():
            k = int(k)
        elif k != DEFAULT and not isinstance(k, int):
            raise ValueError(f"key {k!r}: expected a number of vehicles (quoted, e.g. \"600\") or \"default\"; "
                             "a relative fleet such as \"1.25x\" takes the default")
        out[k] = r
    return out


#: The longest episode: a year of one-second steps.
MAX_HORIZON_S = 366 * 86_400


def _horizon_cap(seconds: int) -> int:
    if seconds > MAX_HORIZON_S:
        raise ValueError(f"at most {MAX_HORIZON_S} s (366 days): the simulator counts steps, arrival times and "
                         "deadlines in 32-bit seconds, and draws every passenger of an episode before it runs, so "
                         "its memory grows with the horizon (the stages check that against the machine's below "
                         "this cap)")
    return seconds


# ---------------------------------------------------------------------------- sim
class SimParams(Section):
    horizon_s: Annotated[int, Field(gt=0), AfterValidator(_horizon_cap)]  # T, steps (seconds) per episode
    rebalance_interval: PosInt  # Delta, seconds between decisions
    # k of Neighbor(i), nearest by travel time: a number; "all", every other zone (k = n - 1); or
    # "min(K, n-1)", K capped at the network's size.
    neighbors: Annotated[int, Field(ge=1)] | Literal["all"] | Annotated[str, Field(pattern=NEIGHBORS_CAPPED)]
    # dpr of the RL action: the share of a node's idle vehicles one action sends; one number for every
    # fleet, or one per number of vehicles with "default" for the others (see sim/env.py).
    dispatch_ratio: Ratio | dict[Annotated[int, Field(ge=1)] | Literal["default"], Ratio]
    obs_due_intervals: Annotated[int, Field(ge=1, le=50)]  # K, look-ahead of the observation
    backpressure_scale_miles: PosFloat  # beta (miles) of BackPressure's score function f
    backpressure_pull: Literal["waiting", "all", "all_before"]  # who pulls (sim/policies/backpressure.py)
    backpressure_f: Literal["log", "linear", "sqrt"]  # f(v) = beta ln(1 + v) | beta v | beta sqrt(v)
    costsensitive_time_limit_s: PosFloat  # HiGHS time limit per CostSensitive decision
    costsensitive_lookahead_intervals: Annotated[int, Field(ge=0, le=50)]  # H: v_i = idle + due within H
    costsensitive_pairs: Literal["all", "surplus_to_short"]  # the program over every pair, or the sparser one
    invalid_action: Literal["raise", "clip"]  # a decision breaking sum_j y_ij <= v_i
    # Mean (s) of each passenger's exponential patience (sim/core.py); None: passengers wait for ever.
    patience_s: PosFloat | None

    @field_validator("dispatch_ratio", mode="before")
    @classmethod
    def _vehicle_keys(cls, v: object) -> object:
        return vehicle_keys(v)

    def dispatch_ratio_for(self, vehicles: int) -> float:
        """dpr for a fleet of ``vehicles``: the one number, or the mapping's entry for it, or its default."""
        from common.errors import UserError

        ratios = self.dispatch_ratio
        if not isinstance(ratios, dict):
            return float(ratios)
        ratio = ratios.get(vehicles, ratios.get(DEFAULT))
        if ratio is None:
            raise UserError(f"sim.dispatch_ratio: no ratio for a fleet of {vehicles} vehicles; expected a key "
                            f"\"{vehicles}\", a \"default\" or a single number")
        return float(ratio)

    @model_validator(mode="after")
    def _whole_intervals(self) -> SimParams:
        if self.horizon_s % self.rebalance_interval:
            raise ValueError(f"sim.horizon_s ({self.horizon_s}) must be a multiple of sim.rebalance_interval "
                             f"({self.rebalance_interval})")
        return self


# ------------------------------------------------------------------------- reward
class RewardParams(Section):
    """The units of the paper's reward -sum p - alpha * EVMT (see sim/objective.py)."""

    evmt_unit: Literal["max_row_sum", "miles"]
    queue_weights: Literal["arrival_share", "none"]
    # w: each rider who leaves unserved (sim.patience_s) costs w in the PPO reward, -w per abandonment.
    abandon_weight: NonNegFloat


# ----------------------------------------------------------------------- evaluate
class EvalParams(Section):
    episodes: Annotated[int, Field(ge=1, le=10_000)]
    seed: Seed
    fleets: list[Fleet]  # vehicles, or "<f>x": f times the fluid bound (sim/fleets.py)
    # Names are checked against the policy registry by the stages that run them (sim.policies.check_names).
    policies: list[str]
    # Test episodes: drawn from the Poisson model, or the held-out weekdays' recorded trips replayed (sim/replay.py).
    arrivals: Literal["poisson", "replay"]
    # With replay: how long a replayed passenger rides, t_ij = d_ij / speed (model), or its recorded
    # trip time (recorded). Empty vehicles always take t_ij.
    replay_trip_time: Literal["model", "recorded"]

    @field_validator("fleets", "policies")
    @classmethod
    def _unique(cls, v: list) -> list:
        if not v:
            raise ValueError("expected a non-empty list")
        if len(set(v)) != len(v):
            raise ValueError(f"duplicate entries in {v}")
        return v

    @model_validator(mode="after")
    def _recorded_times_need_replay(self) -> EvalParams:
        if self.replay_trip_time == "recorded" and self.arrivals != "replay":
            raise ValueError("eval.replay_trip_time: recorded needs eval.arrivals: replay (Poisson passengers "
                             "have no recorded trip time)")
        return self


# ---------------------------------------------------------------------------- ray
class RayParams(Section):
    """Fan-out of training runs and evaluations as Ray tasks (sim/fanout.py)."""

    workers: Annotated[int, Field(ge=1, le=1024)]  # tasks at a time on the local Ray, one core each
    # An existing Ray cluster ("auto", "host:6379"); None: the RAY_ADDRESS environment variable
    # if set, else a local Ray on ``workers`` cores, started and stopped by each stage.
    address: str | None


# ---------------------------------------------------------------------------- ppo
class SweepParams(Section):
    alphas: list[NonNegFloat]
    fleet: Fleet | None  # None: the first of eval.fleets
    # Which alphas start from the train stage's policy of the same fleet and seed instead of from
    # scratch: below (the alphas under the top-level alpha fine-tune it; that alpha itself is it),
    # all (every alpha fine-tunes it), none (every alpha from scratch, the paper's way). See sim/sweep.py.
    warm_start: Literal["below", "all", "none"]
    iterations: PosInt  # of a policy trained from scratch
    warm_iterations: PosInt  # of a fine-tuning of the train stage's policy
    seeds: Annotated[int, Field(ge=1, le=100)]  # training seeds per alpha

    @field_validator("alphas")
    @classmethod
    def _alphas(cls, v: list) -> list:
        if not v or len(set(v)) != len(v):
            raise ValueError(f"expected a non-empty list of distinct values, got {v}")
        return v


#: The keys of ``ppo`` a profile may replace (everything but the profile machinery itself).
PROFILE_KEYS = frozenset({
    "iterations", "episodes_per_iteration", "epochs", "minibatch", "lr", "anneal_lr", "gamma", "gae_lambda",
    "clip_coef", "clip_value", "ent_coef", "vf_coef", "max_grad_norm", "architecture", "hidden", "layers",
    "zone_hidden", "zone_embed", "norm_obs", "reward_memory",
    "norm_reward", "checkpoint_every", "validation_episodes", "validation_seed", "seeds", "device", "sweep",
})


class PPOParams(Section):
    """PPO's settings (sim/ppo): the run's values, or with ``profile`` those of ``profiles[profile]``
    where it lists them. gamma and the 2 x 256 tanh networks are the paper's (Section 5.3, Table 3);
    the other algorithm constants are CleanRL's PPO defaults."""

    profile: str | None  # None: the values below as written
    # Of each train-stage policy: one number, or one per number of vehicles with "default" for the others.
    iterations: PosInt | dict[Annotated[int, Field(ge=1)] | Literal["default"], PosInt]
    episodes_per_iteration: PosInt  # whole episodes of sim.horizon_s per iteration
    epochs: PosInt
    minibatch: PosInt
    lr: PosFloat
    anneal_lr: bool
    gamma: Annotated[float, Field(gt=0, le=1)]
    gae_lambda: Annotated[float, Field(ge=0, le=1)]
    clip_coef: PosFloat
    clip_value: bool
    ent_coef: NonNegFloat
    vf_coef: NonNegFloat
    max_grad_norm: PosFloat
    # mlp: perceptrons of the whole observation (the paper's) | shared: one network for every zone (sim/ppo/agent.py)
    architecture: Literal["mlp", "shared"]
    hidden: Annotated[int, Field(ge=1, le=4096)]  # mlp: units per hidden layer
    layers: Annotated[int, Field(ge=1, le=8)]  # mlp: hidden layers
    zone_hidden: Annotated[int, Field(ge=1, le=1024)]  # shared: units of each zone's encoder
    zone_embed: Annotated[int, Field(ge=1, le=1024)]  # shared: size of the query and key of a zone
    norm_obs: bool
    norm_reward: bool
    # Iterations of returns the reward scale is estimated from: None, the whole run (CleanRL's running
    # statistics); N, an exponential memory of about N iterations (sim/ppo/algorithm.py, scale_rewards).
    reward_memory: PosInt | None
    checkpoint_every: PosInt  # iterations between checkpoints (and validation against MaxWeight)
    validation_episodes: Annotated[int, Field(ge=1, le=1000)]
    validation_seed: Seed
    seeds: Annotated[int, Field(ge=1, le=100)]  # training seeds per fleet: seed, seed + 1, ...
    # Where the gradient steps run: auto is cuda when PyTorch sees a GPU, else cpu.
    device: Literal["auto", "cpu", "cuda"]
    sweep: SweepParams
    profiles: dict[str, dict]

    @field_validator("iterations", mode="before")
    @classmethod
    def _vehicle_keys(cls, v: object) -> object:
        return vehicle_keys(v)

    def iterations_for(self, vehicles: int) -> int:
        """The train stage's iterations at a fleet of ``vehicles``."""
        from common.errors import UserError

        its = self.iterations
        if not isinstance(its, dict):
            return its
        value = its.get(vehicles, its.get(DEFAULT))
        if value is None:
            raise UserError(f"ppo.iterations: no budget for a fleet of {vehicles} vehicles; expected a key "
                            f"\"{vehicles}\", a \"default\" or a single number")
        return value

    @field_validator("profiles")
    @classmethod
    def _profiles(cls, v: dict) -> dict:
        for name, values in v.items():
            if not isinstance(values, dict):
                raise ValueError(f"profile {name!r}: expected a mapping of ppo keys to values")
            if unknown := sorted(set(values) - PROFILE_KEYS):
                raise ValueError(f"profile {name!r}: unknown key {unknown[0]!r}; a profile sets keys of ppo "
                                 f"({', '.join(sorted(PROFILE_KEYS))})")
            if not isinstance(values.get("sweep", {}), dict):
                raise ValueError(f"profile {name!r}: sweep must be a mapping of ppo.sweep keys")
        return v

    @model_validator(mode="after")
    def _known_profile(self) -> PPOParams:
        if self.profile is not None and self.profile not in self.profiles:
            raise ValueError(f"ppo.profile: unknown profile {self.profile!r}; expected null or one of "
                             f"{', '.join(self.profiles) or '(none defined in ppo.profiles)'}")
        for name in self.profiles:  # every profile must give valid values, the one in use or not
            self._apply(name)
        return self

    def _apply(self, name: str) -> PPOParams:
        raw = self.model_dump(mode="python")
        over = dict(self.profiles[name])
        raw["sweep"].update(over.pop("sweep", {}))
        raw.update(over)
        raw["profile"], raw["profiles"] = None, {}  # validated without its profiles: they are checked here
        try:
            applied = type(self).model_validate(raw)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            raise ValueError(f"profile {name!r}: {where}: {err['msg']} (got {err.get('input')!r})") from None
        return applied.model_copy(update={"profiles": self.profiles})

    def resolved(self) -> PPOParams:
        """The values a run uses: these, with the profile's in place of the keys it lists (its ``profile``
        then None, and ``profiles`` kept)."""
        return self if self.profile is None else self._apply(self.profile)


# --------------------------------------------------------------- the stages' views
class _Simulates(StageParams):
    seed: Seed
    alpha: NonNegFloat  # the weight of EVMT in the PPO reward
    sim: SimParams
    eval: EvalParams
    ppo: PPOParams
    ray: RayParams


class TrainView(_Simulates):
    reward: RewardParams

    @model_validator(mode="after")
    def _values_for_every_fleet(self) -> TrainView:
        check_train(self.sim, self.eval, self.ppo)
        return self


class EvaluateView(_Simulates):
    """ppo: which training seeds' policies are evaluated (ppo.seeds, through its profile)."""


class SweepView(_Simulates):
    reward: RewardParams

    @property
    def sweep_fleet(self) -> int | str:
        """The sweep's fleet: ``ppo.sweep.fleet``, or else the first of ``eval.fleets``."""
        return sweep_fleet(self.eval, self.ppo)

    @model_validator(mode="after")
    def _warm_starts_exist(self) -> SweepView:
        check_sweep(self.alpha, self.sim, self.eval, self.ppo)
        return self


class ReadingsView(StageParams):
    sim: SimParams
    eval: EvalParams  # the fleets


def check_per_fleet(key: str, value: object, fleets: list) -> None:
    """A per-fleet value (one number, or a mapping by number of vehicles) serves every fleet PPO trains
    for: a number of vehicles the mapping does not list, or a relative fleet (its vehicles known only
    from the model), needs the mapping's default."""
    if isinstance(value, dict) and DEFAULT not in value:
        if missing := [f for f in fleets if f not in value]:
            raise ValueError(f"{key} has no value for fleet {', '.join(map(str, missing))} and no default; "
                             f"expected a key for each fleet trained or a \"default\"")


def check_dispatch_ratios(sim: SimParams, fleets: list) -> None:
    check_per_fleet("sim.dispatch_ratio", sim.dispatch_ratio, fleets)


def check_train(sim: SimParams, eval: EvalParams, ppo: PPOParams) -> None:
    """The train stage's checks across sections: every fleet has a dispatch ratio and a budget."""
    check_dispatch_ratios(sim, eval.fleets)
    check_per_fleet("ppo.iterations", ppo.resolved().iterations, eval.fleets)


def sweep_fleet(eval: EvalParams, ppo: PPOParams) -> int | str:
    fleet = ppo.resolved().sweep.fleet
    return eval.fleets[0] if fleet is None else fleet


def check_sweep(alpha: float, sim: SimParams, eval: EvalParams, ppo: PPOParams) -> None:
    """The sweep's checks across sections: its fleet has a dispatch ratio, and a warm start has the train
    stage's policy to start from (its fleet among eval.fleets, its seeds among ppo.seeds)."""
    ppo = ppo.resolved()
    sw, fleet = ppo.sweep, sweep_fleet(eval, ppo)
    check_dispatch_ratios(sim, [fleet])
    if sw.warm_start == "all" or (sw.warm_start == "below" and min(sw.alphas) <= alpha):
        if fleet not in eval.fleets:
            raise ValueError(f"ppo.sweep.fleet ({fleet}) is not among eval.fleets "
                             f"({', '.join(map(str, eval.fleets))}): with ppo.sweep.warm_start: "
                             f"{sw.warm_start} the sweep starts from the train stage's policy of its fleet; "
                             f"add the fleet to eval.fleets or set ppo.sweep.warm_start: none")
        if sw.seeds > ppo.seeds:
            raise ValueError(f"ppo.sweep.seeds ({sw.seeds}) is more than ppo.seeds ({ppo.seeds}): with "
                             f"ppo.sweep.warm_start: {sw.warm_start} each sweep seed starts from the train "
                             f"stage's policy of that seed; expected at most {ppo.seeds}")


def is_relative(fleet: int | str) -> bool:
    return isinstance(fleet, str) and re.match(RELATIVE_FLEET, fleet) is not None
