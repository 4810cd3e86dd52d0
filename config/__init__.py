"""The schema of the whole ``params.yaml``: every package's sections, and the checks across them.

No stage imports this module: each loads its own view (:class:`common.params.StageParams`) from its
package's schema. This is the whole file's check, for ``python -m config`` (by hand, or before a
long run): an unknown key anywhere, a wrong type or an out-of-range value is one line naming the key.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import model_validator

from common import params as common_params
from common.params import PARAMS_FILE, NonNegFloat, Section, Seed
from pipeline.schema import CleanParams, DataParams, DemandParams, FitParams, ModelParams, ZonesParams
from reports.schema import ReportParams
from sim.schema import EvalParams, PPOParams, RayParams, RewardParams, SimParams, check_sweep, check_train

__all__ = ["PARAMS_FILE", "Params", "load", "validate"]


class Params(Section):
    seed: Seed
    alpha: NonNegFloat
    borough: str
    data: DataParams
    clean: CleanParams
    demand: DemandParams
    zones: ZonesParams
    fit: FitParams
    model: ModelParams
    report: ReportParams
    sim: SimParams
    reward: RewardParams
    eval: EvalParams
    ppo: PPOParams
    ray: RayParams

    @model_validator(mode="after")
    def _across_sections(self) -> Params:
        # The network has fit.top_zones zones, so a node has at most top_zones - 1 neighbours.
        # With top_zones "all" the network's size is known only from the data: the env checks k there.
        if isinstance(self.sim.neighbors, int) and self.fit.top_zones != "all" and \
                self.sim.neighbors > self.fit.top_zones - 1:
            raise ValueError(f"sim.neighbors ({self.sim.neighbors}) must be at most fit.top_zones - 1 "
                             f"({self.fit.top_zones - 1}): a zone's neighbours are the other zones of the network")
        if self.demand.arrival_time == "request" and self.data.service != "fhvhv":
            raise ValueError(f"demand.arrival_time is 'request', which only the High Volume FHV records have "
                             f"(request_datetime, 24-column layout); data.service is {self.data.service!r}: set "
                             "data.service: fhvhv or demand.arrival_time: pickup")
        if "PPO" in self.eval.policies:
            check_train(self.sim, self.eval, self.ppo)
        check_sweep(self.alpha, self.sim, self.eval, self.ppo)
        return self


def validate(raw: object, path: Path = PARAMS_FILE) -> Params:
    """Validate an already-parsed params mapping."""
    return common_params.validate(Params, raw, path)


def load(path: str | Path = PARAMS_FILE) -> Params:
    """Read and validate the whole params file."""
    return validate(common_params.read_params(path), Path(path))
