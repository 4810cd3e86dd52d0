"""Schemas of the params sections the data stages own: data, clean, zones, fit, model.

:mod:`config` composes them with the other packages' sections into the schema of
the whole ``params.yaml``.
"""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from common.params import NonNegFloat, PosFloat, Section, ordered_pair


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
        return ordered_pair(v)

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
        span = (t[1].hour - t[0].hour) * 3600 + (t[1].minute - t[0].minute) * 60 + t[1].second - t[0].second
        if span < 60:  # fit counts pickups per minute of the window (the dispersion test)
            raise ValueError(f"window {v[0]}-{v[1]} is {span} s long; it must be at least one minute")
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
    # pipeline/holdout.py: the first this many selected weekdays are fitted, the rest held out
    holdout_fit_days: Annotated[int, Field(ge=2, le=366)] = 10


# -------------------------------------------------------------------------- model
class ModelParams(Section):
    speed_mph: Annotated[float, Field(gt=0, le=100)] = 10.0
    distance: Literal["paper", "haversine"] = "paper"
    travel_time: Literal["speed", "observed"] = "speed"


