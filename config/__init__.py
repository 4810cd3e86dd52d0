"""The schema of the whole ``params.yaml``, and the one loader every stage calls.

Each package owns its sections (:mod:`pipeline.schema`, :mod:`sim.schema`,
:mod:`reports.schema`); this module composes them, adds the checks that span
sections, and validates the whole file before a stage does any work, so a
typo anywhere is caught by the first stage that runs. It imports only those
schema modules, which import only :mod:`common`: the packages themselves never
see each other through it.

Run ``python -m config [PATH]`` to validate a file by hand.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, model_validator

from common import params as common_params
from common.errors import UserError
from common.params import NonNegFloat, PARAMS_FILE, Section
from pipeline.schema import (
    CleanParams, DataParams, DemandParams, FitParams, ModelParams, ZonesParams,
)
from reports.schema import ReportParams
from sim.schema import EvalParams, PPOParams, RayParams, RewardParams, SimParams

__all__ = ["PARAMS_FILE", "Params", "load", "validate"]


class Params(Section):
    seed: Annotated[int, Field(ge=0)] = 0
    alpha: NonNegFloat = 10.0
    borough: str = "Manhattan"
    data: DataParams
    clean: CleanParams = CleanParams()
    demand: DemandParams = DemandParams()
    zones: ZonesParams = ZonesParams()
    fit: FitParams = FitParams()
    model: ModelParams = ModelParams()
    report: ReportParams = ReportParams()
    sim: SimParams = SimParams()
    reward: RewardParams = RewardParams()
    eval: EvalParams = EvalParams()
    ppo: PPOParams = PPOParams()
    ray: RayParams = RayParams()

    @model_validator(mode="after")
    def _across_sections(self) -> "Params":
        # The network has fit.top_zones zones, so a node has at most top_zones - 1 neighbours.
        # With top_zones "all" the network's size is known only from the data: the env checks k there.
        if isinstance(self.sim.neighbors, int) and self.fit.top_zones != "all" and \
                self.sim.neighbors > self.fit.top_zones - 1:
            raise ValueError(
                f"sim.neighbors ({self.sim.neighbors}) must be at most fit.top_zones - 1 "
                f"({self.fit.top_zones - 1}): a zone's neighbours are the other zones of the network"
            )
        if isinstance(self.sim.dispatch_ratio, dict):
            # The fleets PPO is trained for: eval.fleets when PPO is evaluated, and the sweep's fleet.
            trained = list(dict.fromkeys([*(self.eval.fleets if "PPO" in self.eval.policies else []),
                                          self.sweep_fleet]))
            ratios = self.sim.dispatch_ratio
            if missing := [m for m in trained if m not in ratios and "default" not in ratios]:
                raise ValueError(f"sim.dispatch_ratio has no ratio for fleet {', '.join(map(str, missing))} "
                                 f"(PPO is trained for fleets {', '.join(map(str, trained))})")
        sw = self.ppo.sweep
        uses_main = sw.warm_start == "all" or (sw.warm_start == "below" and min(sw.alphas) <= self.alpha)
        if uses_main:
            # Some alpha starts from the train stage's policy, which exists only for eval.fleets and ppo.seeds.
            if self.sweep_fleet not in self.eval.fleets:
                raise ValueError(f"ppo.sweep.fleet ({self.sweep_fleet}) is not among eval.fleets "
                                 f"({', '.join(map(str, self.eval.fleets))}): with ppo.sweep.warm_start: "
                                 f"{sw.warm_start} the sweep starts from the train stage's policy of its fleet; "
                                 f"add the fleet to eval.fleets or set ppo.sweep.warm_start: none")
            if sw.seeds > self.ppo.seeds:
                raise ValueError(f"ppo.sweep.seeds ({sw.seeds}) is more than ppo.seeds ({self.ppo.seeds}): with "
                                 f"ppo.sweep.warm_start: {sw.warm_start} each sweep seed starts from the train "
                                 f"stage's policy of that seed; expected at most {self.ppo.seeds}")
        return self


    @property
    def sweep_fleet(self) -> int | str:
        """The sweep's fleet: ``ppo.sweep.fleet``, or else the first of ``eval.fleets``."""
        return self.eval.fleets[0] if self.ppo.sweep.fleet is None else self.ppo.sweep.fleet


def validate(raw: object, path: Path = PARAMS_FILE) -> Params:
    """Validate an already-parsed params mapping."""
    return common_params.validate(Params, raw, path)


def mixed_keys(raw: object, key: str = "") -> str | None:
    """The first mapping of ``raw`` (by its dotted key) whose keys mix numbers and text, else None.

    DVC sorts a mapping's keys when it writes dvc.lock, and numbers beside text make it fail
    after the stage has run; a params file must write such keys all quoted.
    """
    if not isinstance(raw, dict):
        return None
    if len({isinstance(k, str) for k in raw}) > 1:
        return key
    return next((found for k, v in raw.items() if (found := mixed_keys(v, f"{key}.{k}" if key else str(k)))), None)


def load(path: str | Path = PARAMS_FILE) -> Params:
    """Read and validate the whole params file."""
    path = Path(path)
    raw = common_params.read_yaml(path)
    if key := mixed_keys(raw):
        raise UserError(f"{path}: invalid parameters: '{key}': mixes number and text keys, which DVC cannot "
                        'sort when it writes dvc.lock; quote every key ("1000", "1.25x", "default")')
    return validate(raw, path)
