"""Load and validate `params.yaml`.

Every stage calls :func:`load` and then reads only its own section (plus the
shared top-level keys ``seed``, ``alpha`` and ``borough``). The whole file is
validated each time, so a typo anywhere is caught by the first stage that runs:
an unknown key, a wrong type or an out-of-range value is a
:class:`~pipeline.errors.PipelineError` that names the key.

Run ``python -m pipeline.params [PATH]`` to validate a file by hand.
"""

from __future__ import annotations

import datetime as dt
import sys
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pipeline.errors import PipelineError, run_main

PARAMS_FILE = Path("params.yaml")

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
PosInt = Annotated[int, Field(gt=0)]


class Section(BaseModel):
    """A params section: unknown keys and silent type coercion are errors."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


def _ordered_pair(v: list, name: str = "range") -> list:
    if len(v) != 2 or v[0] > v[1]:
        raise ValueError(f"expected [low, high] with low <= high, got {v}")
    return v


# --------------------------------------------------------------------------- data
class HttpParams(Section):
    connect_timeout_s: PosFloat = 10.0
    read_timeout_s: PosFloat = 60.0
    retries: Annotated[int, Field(ge=0, le=20)] = 4
    backoff_s: NonNegFloat = 2.0


class UrlParams(Section):
    trips: str
    zones: str
    lookup: str

    @field_validator("trips", "zones", "lookup")
    @classmethod
    def _http(cls, v: str) -> str:
        if not v.startswith(("http://", "https://")):
            raise ValueError(f"expected an http(s) URL, got {v!r}")
        return v

    @field_validator("trips")
    @classmethod
    def _template(cls, v: str) -> str:
        try:
            v.format(year=2019, month=12)
        except (KeyError, IndexError, ValueError) as exc:
            raise ValueError(f"URL template {v!r} may only use {{year}} and {{month}}: {exc}") from None
        return v


class LocalParams(Section):
    trips: str | None = None
    zones: str | None = None
    lookup: str | None = None


class DataParams(Section):
    source: Literal["sample", "tlc", "local"] = "sample"
    year: Annotated[int, Field(ge=2009, le=2100)] = 2019
    month: Annotated[int, Field(ge=1, le=12)] = 12
    sample_rows: Annotated[int, Field(ge=10_000, le=50_000_000)] = 6_896_317
    urls: UrlParams
    http: HttpParams = HttpParams()
    local: LocalParams = LocalParams()

    @model_validator(mode="after")
    def _local_complete(self) -> "DataParams":
        if self.source == "local":
            missing = [k for k in ("trips", "zones", "lookup") if getattr(self.local, k) is None]
            if missing:
                raise ValueError(
                    "data.source is 'local' but data.local." + ", data.local.".join(missing) + " is not set"
                )
        return self


# -------------------------------------------------------------------------- clean
class CleanParams(Section):
    window: list[str] = ["08:00", "09:00"]
    trip_time_s: list[Annotated[int, Field(ge=0)]] = [60, 7200]
    distance_mi: list[NonNegFloat] = [0.1, 20.0]
    ratecodes: list[Annotated[int, Field(ge=1, le=99)]] = [1]
    passengers: list[Annotated[int, Field(ge=0, le=9)]] = [1, 6]
    mta_tax: list[NonNegFloat] = [0.5]
    improvement_surcharge: list[NonNegFloat] = [0.3]
    congestion_surcharge: list[NonNegFloat] = [2.5]
    holiday_cutoff: str = "2019-12-22"
    weekdays: list[Annotated[int, Field(ge=0, le=6)]] = [0, 1, 2, 3, 4]

    @field_validator("trip_time_s", "distance_mi", "passengers")
    @classmethod
    def _pair(cls, v: list) -> list:
        return _ordered_pair(v)

    @field_validator("ratecodes", "mta_tax", "improvement_surcharge", "congestion_surcharge", "weekdays")
    @classmethod
    def _nonempty(cls, v: list) -> list:
        if not v:
            raise ValueError("expected a non-empty list")
        return v

    @field_validator("window")
    @classmethod
    def _window(cls, v: list[str]) -> list[str]:
        if len(v) != 2:
            raise ValueError(f"expected [start, end] as HH:MM, got {v}")
        try:
            t = [dt.time.fromisoformat(x) for x in v]
        except ValueError:
            raise ValueError(f"expected [start, end] as HH:MM, got {v}") from None
        if not t[0] < t[1]:
            raise ValueError(f"window start {v[0]} must be before its end {v[1]}")
        return v

    @field_validator("holiday_cutoff")
    @classmethod
    def _date(cls, v: str) -> str:
        try:
            dt.date.fromisoformat(v)
        except ValueError:
            raise ValueError(f"expected a date YYYY-MM-DD, got {v!r}") from None
        return v

    @property
    def window_times(self) -> tuple[dt.time, dt.time]:
        return dt.time.fromisoformat(self.window[0]), dt.time.fromisoformat(self.window[1])

    @property
    def window_seconds(self) -> int:
        a, b = self.window_times
        return (b.hour * 3600 + b.minute * 60 + b.second) - (a.hour * 3600 + a.minute * 60 + a.second)


# -------------------------------------------------------------------------- zones
class ZonesParams(Section):
    metric_crs: str = "EPSG:2263"


# ---------------------------------------------------------------------------- fit
class FitParams(Section):
    top_zones: Annotated[int, Field(ge=2, le=263)] = 20
    min_arrivals: Annotated[int, Field(ge=5)] = 50
    jitter_ties: bool = True


# -------------------------------------------------------------------------- model
class ModelParams(Section):
    speed_mph: Annotated[float, Field(gt=0, le=100)] = 10.0
    distance: Literal["haversine", "paper"] = "haversine"
    travel_time: Literal["speed", "observed"] = "speed"


# ------------------------------------------------------------------------- report
class ReportParams(Section):
    qq_zones: list[Annotated[int, Field(ge=1, le=265)]] = [236, 231, 211]


# ---------------------------------------------------------------------------- sim
class SimParams(Section):
    horizon_s: PosInt = 36_000                  # T, steps (seconds) per episode
    rebalance_interval: PosInt = 100            # Delta, seconds between decisions
    neighbors: Annotated[int, Field(ge=1)] = 15  # k of Neighbor(i), nearest by travel time
    dispatch_ratio: Annotated[float, Field(gt=0, le=1)] = 0.5  # dpr of the RL action
    obs_due_intervals: Annotated[int, Field(ge=1, le=50)] = 3  # K, look-ahead of the observation
    backpressure_scale_miles: PosFloat = 1.0    # beta of BackPressure's f(v) = beta ln(1 + v)
    costsensitive_time_limit_s: PosFloat = 2.0  # HiGHS time limit per CostSensitive decision
    costsensitive_lookahead_intervals: Annotated[int, Field(ge=0, le=50)] = 1  # H: v_i = idle + due within H
    invalid_action: Literal["raise", "clip"] = "raise"  # a decision breaking sum_j y_ij <= v_i

    @model_validator(mode="after")
    def _whole_intervals(self) -> "SimParams":
        if self.horizon_s % self.rebalance_interval:
            raise ValueError(
                f"sim.horizon_s ({self.horizon_s}) must be a multiple of sim.rebalance_interval "
                f"({self.rebalance_interval})"
            )
        return self


# ----------------------------------------------------------------------- evaluate
class EvalParams(Section):
    episodes: Annotated[int, Field(ge=1, le=10_000)] = 10
    seed: Annotated[int, Field(ge=0)] = 0
    fleets: list[Annotated[int, Field(ge=1)]] = [1000, 600]
    policies: list[Literal["MaxWeight", "BackPressure", "Proportional", "CostSensitive", "None", "PPO"]] = [
        "MaxWeight", "BackPressure", "Proportional", "CostSensitive", "None"]

    @field_validator("fleets", "policies")
    @classmethod
    def _unique(cls, v: list) -> list:
        if not v:
            raise ValueError("expected a non-empty list")
        if len(set(v)) != len(v):
            raise ValueError(f"duplicate entries in {v}")
        return v


# ---------------------------------------------------------------------------- ppo
class SweepParams(Section):
    alphas: list[NonNegFloat] = [0.01, 0.1, 1.0, 10.0, 100.0, 1000.0]
    fleet: PosInt = 1000
    iterations: PosInt | None = None   # None: the profile's

    @field_validator("alphas")
    @classmethod
    def _alphas(cls, v: list) -> list:
        if not v or len(set(v)) != len(v):
            raise ValueError(f"expected a non-empty list of distinct values, got {v}")
        return v


class PPOParams(Section):
    profile: Literal["default", "paper", "smoke"] = "default"
    # Overrides of the profile's values (None: keep the profile's), see sim/ppo.py.
    iterations: PosInt | None = None
    episodes_per_iteration: PosInt | None = None
    epochs: PosInt | None = None
    minibatch: PosInt | None = None
    lr: PosFloat | None = None
    checkpoint_every: PosInt | None = None
    validation_episodes: PosInt | None = None
    workers: Annotated[int, Field(ge=1, le=64)] = 2  # training processes run in parallel
    sweep: SweepParams = SweepParams()


# --------------------------------------------------------------------------- root
class Params(Section):
    seed: Annotated[int, Field(ge=0)] = 0
    alpha: NonNegFloat = 10.0
    borough: str = "Manhattan"
    data: DataParams
    clean: CleanParams = CleanParams()
    zones: ZonesParams = ZonesParams()
    fit: FitParams = FitParams()
    model: ModelParams = ModelParams()
    report: ReportParams = ReportParams()
    sim: SimParams = SimParams()
    eval: EvalParams = EvalParams()
    ppo: PPOParams = PPOParams()


def _format_errors(exc: ValidationError, path: Path) -> str:
    lines = [f"{path}: invalid parameters:"]
    for err in exc.errors():
        key = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            lines.append(f"  unknown key '{key}'")
        elif err["type"] == "missing":
            lines.append(f"  missing key '{key}'")
        else:
            msg = err["msg"].removeprefix("Value error, ")
            lines.append(f"  '{key}': {msg} (got {err.get('input')!r})")
    return "\n".join(lines)


def validate(raw: object, path: Path = PARAMS_FILE) -> Params:
    """Validate an already-parsed params mapping."""
    if not isinstance(raw, dict):
        raise PipelineError(f"{path}: expected a mapping of sections at the top level")
    try:
        return Params.model_validate(raw)
    except ValidationError as exc:
        raise PipelineError(_format_errors(exc, path)) from None


def load(path: str | Path = PARAMS_FILE) -> Params:
    """Read and validate the params file."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise PipelineError(f"{path}: parameters file not found (run from the repository root)") from None
    except yaml.YAMLError as exc:
        raise PipelineError(f"{path}: not valid YAML: {exc}") from None
    return validate(raw, path)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    path = Path(argv[0]) if argv else PARAMS_FILE
    load(path)
    print(f"{path}: ok")


if __name__ == "__main__":
    run_main(main)
