"""Schemas of the params sections the data stages own (data, clean, demand, zones, fit, model), and
each data stage's view of the file (:class:`common.params.StageParams`: the sections it reads).

The values are in ``params.yaml`` only: no field here has a default. :mod:`config` composes these
sections with the other packages' into the schema of the whole file.
"""

from __future__ import annotations

import datetime as dt
import re
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from common.contracts.demand_model import clock, parse_clock
from common.errors import UserError
from common.params import NonNegFloat, PosFloat, Section, Seed, StageParams, ordered_pair


# --------------------------------------------------------------------------- data
class HttpParams(Section):
    connect_timeout_s: PosFloat
    read_timeout_s: PosFloat
    retries: Annotated[int, Field(ge=0, le=20)]
    backoff_s: NonNegFloat


class UrlParams(Section):
    trips: str        # the yellow-trip template (data.service: yellow)
    fhvhv_trips: str  # the High Volume FHV template (data.service: fhvhv)
    zones: str
    lookup: str

    @field_validator("trips", "fhvhv_trips", "zones", "lookup")
    @classmethod
    def _http(cls, v: str) -> str:
        if not v.startswith(("http://", "https://")):
            raise ValueError(f"expected an http(s) URL, got {v!r}")
        return v

    @field_validator("trips", "fhvhv_trips")
    @classmethod
    def _template(cls, v: str) -> str:
        try:
            v.format(year=2019, month=12)
        except (KeyError, IndexError, ValueError) as exc:
            raise ValueError(f"URL template {v!r} may only use {{year}} and {{month}}: {exc}") from None
        return v


class LocalParams(Section):
    trips: str | list[str] | None  # one parquet, or one per month of data.months (in its order)
    zones: str | None
    lookup: str | None

    @field_validator("trips")
    @classmethod
    def _trips(cls, v: str | list[str] | None) -> str | list[str] | None:
        if isinstance(v, list) and not v:
            raise ValueError("expected a path or a non-empty list of paths (one per month of data.months)")
        return v


MONTH_RE = re.compile(r"^(\d{4})-(\d{2})$")
MONTH_RANGE = ".."  # "2019-10..2019-12": every month from the first to the last, both included
FIRST_YEAR, LAST_YEAR = 2009, 2100  # the TLC's yellow-trip files start in January 2009
#: The trip records a run reads: the TLC's yellow taxis (the paper's) or its High Volume For-Hire Vehicles.
SERVICES = ("yellow", "fhvhv")
#: The TLC's High Volume FHV records begin with February 2019 (TLC trip record data page).
FHVHV_FIRST_MONTH = (2019, 2)
#: hvfhs_license_num -> company (TLC, Data Dictionary - High Volume FHV Trip Records).
FHVHV_COMPANIES = {"HV0002": "Juno", "HV0003": "Uber", "HV0004": "Via", "HV0005": "Lyft"}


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
    source: Literal["sample", "tlc", "local"]
    service: Literal["yellow", "fhvhv"]
    year: Annotated[int, Field(ge=2009, le=2100)]
    month: Annotated[int, Field(ge=1, le=12)]
    # null: the one month data.year/data.month. Else a list of "YYYY-MM" (sorted here), or the range
    # "YYYY-MM..YYYY-MM"; data.year/data.month are then not used.
    months: list[str] | None
    sample_rows: Annotated[int, Field(ge=10_000, le=50_000_000)]  # per month (service yellow)
    sample_rows_fhvhv: Annotated[int, Field(ge=10_000, le=50_000_000)]  # per month (service fhvhv)
    urls: UrlParams
    http: HttpParams
    local: LocalParams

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

    @property
    def service_sample_rows(self) -> int:
        """The sample city's rows per month of ``service``."""
        return self.sample_rows_fhvhv if self.service == "fhvhv" else self.sample_rows

    @property
    def trips_template(self) -> str:
        """The trips URL template of ``service``."""
        return self.urls.fhvhv_trips if self.service == "fhvhv" else self.urls.trips

    @property
    def trips_url_param(self) -> str:
        """The key of :attr:`trips_template`, as messages name it."""
        return "data.urls.fhvhv_trips" if self.service == "fhvhv" else "data.urls.trips"

    @model_validator(mode="after")
    def _fhvhv_months(self) -> "DataParams":
        if self.service == "fhvhv":
            early = [month_label(*m) for m in self.month_list if m < FHVHV_FIRST_MONTH]
            if early:
                key = "data.months" if self.months else "data.year/data.month"
                raise ValueError(f"{key}: {', '.join(early)} is before {month_label(*FHVHV_FIRST_MONTH)}, when the "
                                 "TLC's High Volume FHV records (data.service: fhvhv) begin")
        return self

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
            urls = {self.trips_template.format(year=y, month=m) for y, m in self.month_list}
            if len(urls) < len(self.month_list):
                raise ValueError(f"{self.trips_url_param}: expected a template with {{year}} and {{month}} for the "
                                 f"months of data.months, got {self.trips_template!r} (the same URL for several)")
        return self


# -------------------------------------------------------------------------- clean
class FhvhvCleanParams(Section):
    """The High Volume FHV rules (``clean.fhvhv``); the window, weekdays and holiday cut-off are clean's own."""

    trip_time_s: list[Annotated[int, Field(ge=0)]]
    trip_miles: list[NonNegFloat]  # the 24-column layout only: the 2019 one has no miles
    companies: list[str]
    exclude_shared_matched: bool
    exclude_access_a_ride: bool  # the 24-column layout only

    @field_validator("trip_time_s", "trip_miles")
    @classmethod
    def _pair(cls, v: list) -> list:
        return ordered_pair(v)

    @field_validator("companies")
    @classmethod
    def _companies(cls, v: list[str]) -> list[str]:
        known = ", ".join(f"{k} ({name})" for k, name in FHVHV_COMPANIES.items())
        if not v or len(set(v)) != len(v):
            raise ValueError(f"expected a non-empty list of distinct license numbers among {known}, got {v!r}")
        if unknown := [c for c in v if c not in FHVHV_COMPANIES]:
            raise ValueError(f"unknown company {', '.join(map(repr, unknown))}; expected license numbers among "
                             f"{known}")
        return v


class CleanParams(Section):
    trip_time_s: list[Annotated[int, Field(ge=0)]]
    distance_mi: list[NonNegFloat]
    ratecodes: list[Annotated[int, Field(ge=1, le=99)]]
    passengers: list[Annotated[int, Field(ge=0, le=9)]]
    mta_tax: list[NonNegFloat]
    improvement_surcharge: list[NonNegFloat]
    congestion_surcharge: list[NonNegFloat]
    holiday_cutoff: str
    weekdays: list[Annotated[int, Field(ge=0, le=6)]]
    fhvhv: FhvhvCleanParams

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

    @field_validator("holiday_cutoff")
    @classmethod
    def _date(cls, v: str) -> str:
        try:
            dt.date.fromisoformat(v)
        except ValueError:
            raise ValueError(f"expected a date YYYY-MM-DD, got {v!r}") from None
        return v


# ------------------------------------------------------------------------- demand
# "06:00..22:00/60m": bins of 60 minutes from 06:00 to 22:00 (as data.months' "2019-10..2019-12")
BINS_RE = re.compile(r"^\s*([0-9:]+)\s*\.\.\s*([0-9:]+)\s*/\s*(\d+)\s*m\s*$")
MIN_BIN_S = 60  # fit counts each bin's pickups per minute (the dispersion and trend tests)
#: At most this many bins: each is fitted, tested and written as a rate matrix of its own, and the simulator
#: keeps a table per bin; 96 is a whole day in 15-minute bins, below which most zone-bins of a month hold too
#: few pickups to fit.
MAX_BINS = 96
#: The paper's one bin: weekday pickups 8-9 AM (Section 5.1).
PAPER_BINS = [["08:00", "09:00"]]


def clock_seconds(text: object) -> int:
    """HH:MM or HH:MM:SS (00:00 to 24:00) as seconds after midnight; ValueError naming the value."""
    if isinstance(text, int) and not isinstance(text, bool):
        # YAML 1.1 reads an unquoted 22:00 as the base-60 number 1320
        raise ValueError(f"expected a time of day \"HH:MM\", got the number {text} (quote times in YAML)")
    try:
        return parse_clock(text, "time of day")
    except UserError as exc:
        raise ValueError(str(exc).removeprefix("time of day: ")) from None


def clock_text(seconds: int) -> str:
    """Seconds after midnight as HH:MM, or HH:MM:SS when they are not whole minutes."""
    return clock(seconds) if seconds % 60 else clock(seconds)[:5]


def _bins_range(text: str) -> list[list[str]]:
    """``"HH:MM..HH:MM/<N>m"``: contiguous bins of N minutes over the span (N must divide it)."""
    m = BINS_RE.match(text)
    if m is None:
        raise ValueError(f"expected a list of [start, end] times or \"HH:MM..HH:MM/<minutes>m\", got {text!r}")
    start, end, step = clock_seconds(m[1]), clock_seconds(m[2]), int(m[3]) * 60
    if not start < end:
        raise ValueError(f"the range {m[1]}..{m[2]} ends before it starts")
    if step < MIN_BIN_S or (end - start) % step:
        raise ValueError(f"the step of {int(m[3])} minutes must be at least 1 and divide the "
                         f"{(end - start) // 60} minutes from {m[1]} to {m[2]}")
    return [[clock_text(a), clock_text(a + step)] for a in range(start, end, step)]


def parse_bins(value: object) -> list[list[str]]:
    """``demand.bins`` as a list of [start, end] strings; ValueError for anything that is not
    contiguous [start, end) windows of at least a minute within one day, in time order, or for more than
    :data:`MAX_BINS` of them."""
    out = _parse_bins(value)
    if len(out) > MAX_BINS:
        raise ValueError(f"{len(out)} bins; at most {MAX_BINS} (a day in 15-minute bins): each bin is fitted and "
                         "written as its own rate matrix, and finer bins leave too few pickups per zone to fit")
    return out


def _parse_bins(value: object) -> list[list[str]]:
    if isinstance(value, str):
        return _bins_range(value)
    if not isinstance(value, list) or not value:
        raise ValueError(f"expected a non-empty list of [start, end] times or \"HH:MM..HH:MM/<minutes>m\", "
                         f"got {value!r}")
    out, prev_end = [], None
    for k, pair in enumerate(value):
        if not isinstance(pair, list) or len(pair) != 2:
            raise ValueError(f"bin {k}: expected [start, end] as \"HH:MM\" strings, got {pair!r}")
        a, b = (clock_seconds(x) for x in pair)
        if b <= a:
            raise ValueError(f"bin {k} {pair[0]}-{pair[1]} ends before it starts (start inclusive, end exclusive)")
        if b - a < MIN_BIN_S:
            raise ValueError(f"bin {k} {pair[0]}-{pair[1]} is {b - a} s long; each bin must end at least one "
                             "minute after it starts")
        if prev_end is not None and a != prev_end:
            raise ValueError(f"bin {k} starts at {pair[0]}, not where bin {k - 1} ends ({value[k - 1][1]}); "
                             "bins must be contiguous and in time order")
        out.append([pair[0], pair[1]])
        prev_end = b
    return out


class DemandParams(Section):
    # Contiguous [start, end) time-of-day bins; the rate of each OD pair is constant within a bin.
    # clean keeps the pickups of their span, fit tests each bin, demand writes a rate matrix per bin.
    bins: list[list[str]]
    # The arrival time of a passenger: the pickup, or (High Volume FHV, 24-column layout) the request.
    arrival_time: Literal["pickup", "request"]

    @field_validator("bins", mode="before")
    @classmethod
    def _bins(cls, v: object) -> list[list[str]]:
        return parse_bins(v)

    @property
    def bin_seconds(self) -> tuple[tuple[int, int], ...]:
        """Each bin as (start, end) seconds after midnight (the demand-model contract's ``bins``)."""
        return tuple((clock_seconds(a), clock_seconds(b)) for a, b in self.bins)

    @property
    def span(self) -> list[str]:
        """[first start, last end] as written: the window clean keeps."""
        return [self.bins[0][0], self.bins[-1][1]]


# -------------------------------------------------------------------------- zones
class ZonesParams(Section):
    metric_crs: str


# ---------------------------------------------------------------------------- fit
class FitParams(Section):
    # The busiest zones the model keeps; "all": every zone of the connected network (64 in Manhattan:
    # the paper's 63 zones and Randalls Island, 194, which the authors' published matrix leaves out).
    top_zones: Annotated[int, Field(ge=2, le=263)] | Literal["all"]
    min_arrivals: Annotated[int, Field(ge=5)]
    jitter_ties: bool
    # pipeline/holdout.py: the first this many selected weekdays are fitted, the rest held out
    holdout_fit_days: Annotated[int, Field(ge=2, le=366)]


# -------------------------------------------------------------------------- model
class ModelParams(Section):
    speed_mph: Annotated[float, Field(gt=0, le=100)]
    distance: Literal["paper", "haversine"]
    travel_time: Literal["speed", "observed"]




# --------------------------------------------------------------- the stages' views
class DownloadView(StageParams):
    seed: Seed  # the sample city's generator
    data: DataParams


class CleanView(StageParams):
    borough: str
    clean: CleanParams
    demand: DemandParams  # the span of the bins is the window clean keeps


class ZonesView(StageParams):
    borough: str
    zones: ZonesParams


class FitView(StageParams):
    seed: Seed  # the jitter of same-second pickups
    fit: FitParams


class DemandView(StageParams):
    fit: FitParams  # holdout_fit_days: the fit / held-out split of the recorded trips
    model: ModelParams
