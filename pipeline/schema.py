"""Schemas of the params sections the data stages own: data, clean, zones, fit, model.

:mod:`config` composes them with the other packages' sections into the schema of
the whole ``params.yaml``.
"""

from __future__ import annotations

import datetime as dt
import re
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
    trips: str | list[str] | None = None  # one parquet, or one per month of data.months (in its order)
    zones: str | None = None
    lookup: str | None = None

    @field_validator("trips")
    @classmethod
    def _trips(cls, v: str | list[str] | None) -> str | list[str] | None:
        if isinstance(v, list) and not v:
            raise ValueError("expected a path or a non-empty list of paths (one per month of data.months)")
        return v


MONTH_RE = re.compile(r"^(\d{4})-(\d{2})$")
MONTH_RANGE = ".."  # "2019-10..2019-12": every month from the first to the last, both included
FIRST_YEAR, LAST_YEAR = 2009, 2100  # the TLC's yellow-trip files start in January 2009


def parse_month(text: object) -> tuple[int, int]:
    """``"YYYY-MM"`` -> (year, month); ValueError naming what is wrong."""
    m = MONTH_RE.match(text) if isinstance(text, str) else None
    if m is None:
        raise ValueError(f"expected months as \"YYYY-MM\" strings, got {text!r}")
    year, month = int(m[1]), int(m[2])
    if not 1 <= month <= 12:
        raise ValueError(f"month {text!r} is not a month (MM is 01 to 12)")
    if not FIRST_YEAR <= year <= LAST_YEAR:
        raise ValueError(f"month {text!r} is outside {FIRST_YEAR}-{LAST_YEAR}")
    return year, month


def month_label(year: int, month: int) -> str:
    return f"{year:04d}-{month:02d}"


def _month_range(text: str) -> list[str]:
    first, last = (parse_month(x.strip()) for x in text.split(MONTH_RANGE, 1))
    if first > last:
        raise ValueError(f"range {text!r} ends before it starts")
    out, (y, m) = [], first
    while (y, m) <= last:
        out.append(month_label(y, m))
        y, m = (y + 1, 1) if m == 12 else (y, m + 1)
    return out


class DataParams(Section):
    source: Literal["sample", "tlc", "local"] = "sample"
    year: Annotated[int, Field(ge=2009, le=2100)] = 2019
    month: Annotated[int, Field(ge=1, le=12)] = 12
    # null: the one month data.year/data.month. Else a list of "YYYY-MM" (sorted here), or the range
    # "YYYY-MM..YYYY-MM"; data.year/data.month are then not used.
    months: list[str] | None = None
    sample_rows: Annotated[int, Field(ge=10_000, le=50_000_000)] = 6_896_317  # per month
    urls: UrlParams
    http: HttpParams = HttpParams()
    local: LocalParams = LocalParams()

    @field_validator("months", mode="before")
    @classmethod
    def _months(cls, v: object) -> object:
        if v is None:
            return v
        if isinstance(v, str) and MONTH_RANGE in v:
            return _month_range(v)
        if not isinstance(v, list) or not v:
            raise ValueError(f"expected null, a non-empty list of \"YYYY-MM\" months or a range "
                             f"\"YYYY-MM..YYYY-MM\", got {v!r}")
        parsed = [parse_month(x) for x in v]
        if dupes := sorted({month_label(*p) for p in parsed if parsed.count(p) > 1}):
            raise ValueError(f"lists {', '.join(dupes)} more than once; expected distinct months")
        return [month_label(*p) for p in sorted(parsed)]

    @property
    def month_list(self) -> list[tuple[int, int]]:
        """The months to read, in order: ``months``, or the one month ``year``/``month``."""
        return [parse_month(m) for m in self.months] if self.months else [(self.year, self.month)]

    @model_validator(mode="after")
    def _local_complete(self) -> "DataParams":
        if self.source == "local":
            missing = [k for k in ("trips", "zones", "lookup") if getattr(self.local, k) is None]
            if missing:
                raise ValueError(
                    "data.source is 'local' but data.local." + ", data.local.".join(missing) + " is not set"
                )
            trips = self.local.trips
            n, listed = len(self.month_list), (len(trips) if isinstance(trips, list) else 1)
            if listed != n:
                which = (f"the {n} months of data.months ({', '.join(self.months)})" if self.months
                         else f"one month ({month_label(self.year, self.month)}; data.months is null)")
                raise ValueError(f"data.local.trips: expected one trips parquet per month, in the order of "
                                 f"data.months; got {listed} file{'s' * (listed != 1)} for {which}")
        if self.source == "tlc" and len(self.month_list) > 1:
            urls = {self.urls.trips.format(year=y, month=m) for y, m in self.month_list}
            if len(urls) < len(self.month_list):
                raise ValueError(f"data.urls.trips: expected a template with {{year}} and {{month}} for the "
                                 f"months of data.months, got {self.urls.trips!r} (the same URL for several)")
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
    # The busiest zones the model keeps; "all": every zone of the connected network (64 in Manhattan:
    # the paper's 63 zones and Randalls Island, 194, which the authors' published matrix leaves out).
    top_zones: Annotated[int, Field(ge=2, le=263)] | Literal["all"] = 20
    min_arrivals: Annotated[int, Field(ge=5)] = 50
    jitter_ties: bool = True
    # pipeline/holdout.py: the first this many selected weekdays are fitted, the rest held out
    holdout_fit_days: Annotated[int, Field(ge=2, le=366)] = 10


# -------------------------------------------------------------------------- model
class ModelParams(Section):
    speed_mph: Annotated[float, Field(gt=0, le=100)] = 10.0
    distance: Literal["paper", "haversine"] = "paper"
    travel_time: Literal["speed", "observed"] = "speed"


