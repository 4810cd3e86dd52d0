"""Schemas of the params sections the simulator stages own: sim, eval, ppo.

:mod:`config` composes them with the other packages' sections into the schema of
the whole ``params.yaml``.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from common.params import NonNegFloat, PosFloat, PosInt, Section


Ratio = Annotated[float, Field(gt=0, le=1)]
# A fleet size: vehicles, or "<f>x", f times the fluid bound of the demand model (sim/fleets.py).
Fleet = Annotated[int, Field(ge=1)] | Annotated[str, Field(pattern=r"^\d+(\.\d+)?x$")]
# sim.neighbors' capped form, "min(K, n-1)" (sim.scenario.Scenario.neighbor_count reads it).
NEIGHBORS_CAPPED = r"^min\(\s*[1-9]\d*\s*,\s*n\s*-\s*1\s*\)$"


def quoted_fleets(v: object) -> object:
    """A per-fleet mapping with its quoted numbers of vehicles as numbers: params.yaml quotes every key
    of a mapping that also has text keys ("1.25x", "default"), which config.load requires for DVC's sake."""
    if isinstance(v, dict):
        return {int(k) if isinstance(k, str) and k.isdigit() else k: r for k, r in v.items()}
    return v


def per_fleet(value, fleet: int | None, spec: int | str | None = None):
    """A per-fleet param's value for a fleet of ``fleet`` vehicles written ``spec`` in ``eval.fleets``:
    ``value`` itself when it is one for every fleet (or None), else the mapping's entry for the size as
    written, then for the number of vehicles, then ``default``; else None."""
    if not isinstance(value, dict):
        return value
    for key in (spec, fleet, "default"):
        if key is not None and key in value:
            return value[key]
    return None


# ---------------------------------------------------------------------------- sim
class SimParams(Section):
    horizon_s: PosInt = 36_000                  # T, steps (seconds) per episode
    rebalance_interval: PosInt = 100            # Delta, seconds between decisions
    # k of Neighbor(i), nearest by travel time: a number; "all", every other zone (k = n - 1); or
    # "min(K, n-1)", K capped at the network's size, the authors' final configurations with K = 30
    # (all other zones of the paper's 20, 30 of the whole network's 64).
    neighbors: Annotated[int, Field(ge=1)] | Literal["all"] | Annotated[str, Field(pattern=NEIGHBORS_CAPPED)] \
        = "min(30, n-1)"
    # dpr of the RL action: the share of a node's idle vehicles one action sends; one number for every
    # fleet, or one per fleet size (the paper calls it tunable and gives no value; see sim/env.py).
    # A mapping's "default" entry serves every fleet it does not list (e.g. a relative "1.25x").
    dispatch_ratio: Ratio | dict[Fleet | Literal["default"], Ratio] = 0.5
    obs_due_intervals: Annotated[int, Field(ge=1, le=50)] = 3  # K, look-ahead of the observation
    # BackPressure's readings (sim/policies/backpressure.py; defaults: the closest to the paper's Tables 1-2)
    backpressure_scale_miles: PosFloat = 0.25   # beta (miles) of the score function f
    # who pulls: waiting (nodes with waiting passengers, f(v_j) - d_ji) | all (every node,
    # f(L_j) - f(L_i + 1) - d_ji) | all_before (every node, f(L_j) - f(L_i) - d_ji)
    backpressure_pull: Literal["waiting", "all", "all_before"] = "all_before"
    backpressure_f: Literal["log", "linear", "sqrt"] = "sqrt"  # f(v) = beta ln(1 + v) | beta v | beta sqrt(v)
    costsensitive_time_limit_s: PosFloat = 2.0  # HiGHS time limit per CostSensitive decision
    costsensitive_lookahead_intervals: Annotated[int, Field(ge=0, le=50)] = 1  # H: v_i = idle + due within H
    # CostSensitive's program over every pair (the paper's) or only surplus -> short stations (sparser).
    costsensitive_pairs: Literal["all", "surplus_to_short"] = "all"
    invalid_action: Literal["raise", "clip"] = "raise"  # a decision breaking sum_j y_ij <= v_i
    # Mean (s) of each passenger's exponential patience: one still waiting when it runs out leaves
    # unserved (sim/core.py). None: passengers wait for ever, the paper's model.
    patience_s: PosFloat | None = None

    @field_validator("dispatch_ratio", mode="before")
    @classmethod
    def _quoted_fleets(cls, v: object) -> object:
        return quoted_fleets(v)

    def dispatch_ratio_for(self, fleet: int, spec: int | str | None = None) -> float:
        """dpr for a fleet of ``fleet`` vehicles, given as ``spec`` (e.g. "1.25x"; default: the number).

        A mapping is looked up as :func:`per_fleet` says; a fleet it does not serve is a UserError.
        """
        ratio = per_fleet(self.dispatch_ratio, fleet, spec)
        if ratio is None:
            from common.errors import UserError

            raise UserError(f"sim.dispatch_ratio: no ratio for fleet {fleet}; expected one of "
                            f"{sorted(map(str, self.dispatch_ratio))} or a single number")
        return float(ratio)

    @model_validator(mode="after")
    def _whole_intervals(self) -> "SimParams":
        if self.horizon_s % self.rebalance_interval:
            raise ValueError(
                f"sim.horizon_s ({self.horizon_s}) must be a multiple of sim.rebalance_interval "
                f"({self.rebalance_interval})"
            )
        return self


# ------------------------------------------------------------------------- reward
class RewardParams(Section):
    """The units of the paper's reward -sum p - alpha * EVMT (see sim/objective.py)."""

    # The authors' environment's reading by default: it puts the alpha sweep nearest the paper's Table 1.
    evmt_unit: Literal["max_row_sum", "miles"] = "max_row_sum"
    queue_weights: Literal["arrival_share", "none"] = "arrival_share"
    # w: each rider who leaves unserved (sim.patience_s) costs w in the PPO reward, -w per abandonment.
    abandon_weight: NonNegFloat = 0.0


# ----------------------------------------------------------------------- evaluate
class EvalParams(Section):
    episodes: Annotated[int, Field(ge=1, le=10_000)] = 10
    seed: Annotated[int, Field(ge=0)] = 0
    fleets: list[Fleet] = [1000, 600]  # vehicles, or "<f>x": f times the fluid bound (sim/fleets.py)
    # Names are checked against the policy registry by the stages that run them (sim.policies.check_names).
    policies: list[str] = [
        "MaxWeight", "BackPressure", "Proportional", "CostSensitive", "None"]
    # Test episodes: drawn from the Poisson model, or the held-out weekdays' recorded trips replayed (sim/replay.py).
    arrivals: Literal["poisson", "replay"] = "poisson"
    # With replay: how long a replayed passenger rides, t_ij = d_ij / speed as on the Poisson episodes (model),
    # or its recorded trip time (recorded). Empty vehicles always take t_ij.
    replay_trip_time: Literal["model", "recorded"] = "model"

    @field_validator("fleets", "policies")
    @classmethod
    def _unique(cls, v: list) -> list:
        if not v:
            raise ValueError("expected a non-empty list")
        if len(set(v)) != len(v):
            raise ValueError(f"duplicate entries in {v}")
        return v

    @model_validator(mode="after")
    def _recorded_times_need_replay(self) -> "EvalParams":
        if self.replay_trip_time == "recorded" and self.arrivals != "replay":
            raise ValueError("eval.replay_trip_time: recorded needs eval.arrivals: replay (Poisson passengers "
                             "have no recorded trip time)")
        return self


# ---------------------------------------------------------------------------- ray
class RayParams(Section):
    """Fan-out of training runs and evaluations as Ray tasks (sim/fanout.py)."""

    workers: Annotated[int, Field(ge=1, le=1024)] = 2  # tasks at a time on the local Ray, one core each
    # An existing Ray cluster ("auto", "ray://host:10001"); None: the RAY_ADDRESS environment variable
    # if set, else a local Ray on ``workers`` cores, started and stopped by each stage.
    address: str | None = None


# ---------------------------------------------------------------------------- ppo
class SweepParams(Section):
    alphas: list[NonNegFloat] = [0.01, 0.1, 1.0, 10.0, 100.0, 1000.0]
    fleet: Fleet | None = None         # None: the first of eval.fleets (vehicles, or e.g. "1.25x")
    # Iterations of a policy from scratch; None: the profile's sweep budget (sim.train.SWEEP_ITERATIONS,
    # SWEEP_FLEET_ITERATIONS).
    # One number, or one per fleet as ppo.iterations (the sweep's fleet looked up; unlisted: the profile's).
    iterations: PosInt | dict[Fleet | Literal["default"], PosInt] | None = None
    # Which alphas start from the train stage's policy (fleet ppo.sweep.fleet, same seed) instead of
    # from scratch: below (the alphas under the top-level alpha fine-tune it; that alpha itself is it),
    # all (every alpha fine-tunes it), none (every alpha from scratch, the paper's way). See sim/sweep.py.
    warm_start: Literal["below", "all", "none"] = "below"
    # Iterations of a fine-tuning, as ``iterations``; None: the profile's (sim.train.SWEEP_ITERATIONS).
    warm_iterations: PosInt | dict[Fleet | Literal["default"], PosInt] | None = None
    # Training seeds per alpha: one by default (the sweep's six policies already take about a third
    # of the default run); the train stage's policies get ``ppo.seeds``.
    seeds: Annotated[int, Field(ge=1, le=100)] = 1

    @field_validator("iterations", "warm_iterations", mode="before")
    @classmethod
    def _quoted_fleets(cls, v: object) -> object:
        return quoted_fleets(v)

    @field_validator("alphas")
    @classmethod
    def _alphas(cls, v: list) -> list:
        if not v or len(set(v)) != len(v):
            raise ValueError(f"expected a non-empty list of distinct values, got {v}")
        return v


class PPOParams(Section):
    profile: Literal["default", "paper", "smoke"] = "default"
    # Overrides of the profile's values (None: keep the profile's), see sim/train.py.
    # iterations of the train stage's policies: one number, or one per fleet size as sim.dispatch_ratio
    # (a mapping's "default" serves the fleets it does not list; a fleet it does not serve gets the
    # profile's budget for it, sim.train.FLEET_ITERATIONS). The sweep's budgets are ppo.sweep's.
    iterations: PosInt | dict[Fleet | Literal["default"], PosInt] | None = None
    episodes_per_iteration: PosInt | None = None
    epochs: PosInt | None = None
    minibatch: PosInt | None = None
    lr: PosFloat | None = None
    checkpoint_every: PosInt | None = None
    validation_episodes: PosInt | None = None
    # Training seeds per fleet: seed, seed + 1, ... (the top-level seed first); the evaluation reports
    # each and intervals across them (sim/seeds.py).
    seeds: Annotated[int, Field(ge=1, le=100)] = 2
    # Where PPO's gradient steps run: auto is cuda when PyTorch sees a GPU, else cpu (sim/train.py).
    # The rollouts stay on the CPU: one small batch per decision gains nothing from a GPU.
    device: Literal["auto", "cpu", "cuda"] = "auto"
    sweep: SweepParams = SweepParams()

    @field_validator("iterations", mode="before")
    @classmethod
    def _quoted_fleets(cls, v: object) -> object:
        return quoted_fleets(v)
