"""The calendar of a sample month: which days carry which rows.

The sample city is calibrated to December 2019 (:mod:`.paper`), and any other month is built the
same way on its own calendar (``data.months``): its real days of the week, its length, the days
around it and the strays its file carries.

* ``table_days``: the weekdays of the "first three weeks" (days 1-21: always 15 weekdays), the
  days of the paper's demand table (1-21 December).
* ``weekend_days``: the Saturdays and Sundays of days 1-21 (always 6).
* ``late_days``: the 22nd to the end of the month. In December they are the holidays (22-31
  December, "all trips after December 22 are discarded", appendix), quieter; in any other month
  they carry the first three weeks' weekday and weekend rates (:func:`.plan.late_day_rows`), so
  several months make one stationary demand.

Rows dated outside the month (dirt, and a few out-of-window rows) fall on the eve of the month,
the first day of the next one and two strays years away (31 December 2008, 1 January 2009), as
real TLC files have a few; a month whose eve or next day is one of the strays (January 2009) is
not offered.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from functools import cached_property

from pipeline.samplecity.paper import CALIBRATED_MONTH, CALIBRATED_YEAR, DEC20, FIRST_THREE_WEEKS

#: Two strays years away from any month, as real files carry a few.
STRAY_DAYS = (dt.date(2008, 12, 31), dt.date(2009, 1, 1))
#: The first month the sample city makes: its eve and next day must not be strays.
FIRST_MONTH = (2009, 2)
#: The day of the month after which the strays of other years are filed.
STRAY_FILING_DAY = 15
#: December's days with their own volume (Christmas Eve, Christmas, New Year's Eve), relative to a weekday.
DECEMBER_VOLUME = {24: 0.70, 25: 0.50, 31: 0.80}
CHRISTMAS_DAY = 25  # a weekday with the weekend's hourly profile


@dataclass(frozen=True)
class MonthCalendar:
    """The days of one sample month and what each carries (the module docstring)."""

    year: int
    month: int

    @property
    def label(self) -> str:
        return f"{self.year:04d}-{self.month:02d}"

    @property
    def start(self) -> dt.date:
        return dt.date(self.year, self.month, 1)

    @property
    def next_start(self) -> dt.date:
        """The first day of the next month."""
        return dt.date(self.year + self.month // 12, self.month % 12 + 1, 1)

    @property
    def eve(self) -> dt.date:
        return self.start - dt.timedelta(1)

    @property
    def n_days(self) -> int:
        return (self.next_start - self.start).days

    @cached_property
    def days(self) -> tuple[dt.date, ...]:
        return tuple(self.start + dt.timedelta(d) for d in range(self.n_days))

    @property
    def december(self) -> bool:
        """Whether the late days are December's holidays."""
        return self.month == 12

    @cached_property
    def late_days(self) -> tuple[dt.date, ...]:
        return self.days[FIRST_THREE_WEEKS:]

    @cached_property
    def table_days(self) -> tuple[dt.date, ...]:
        return tuple(d for d in self.days[:FIRST_THREE_WEEKS] if d.weekday() < 5)

    @cached_property
    def weekend_days(self) -> tuple[dt.date, ...]:
        return tuple(d for d in self.days[:FIRST_THREE_WEEKS] if d.weekday() >= 5)

    @property
    def dec20(self) -> dt.date | None:
        """20 December 2019, the day the paper singles out, if it is in this month."""
        return DEC20 if (self.year, self.month) == (DEC20.year, DEC20.month) else None

    @property
    def christmas(self) -> dt.date | None:
        return dt.date(self.year, 12, CHRISTMAS_DAY) if self.december else None

    @property
    def special_volume(self) -> dict[dt.date, float]:
        """Days whose out-of-window volume is their own (December's holidays)."""
        return {dt.date(self.year, 12, d): v for d, v in DECEMBER_VOLUME.items()} if self.december else {}

    def contains(self, d: dt.date) -> bool:
        return self.start <= d < self.next_start

    def day_index(self, d: dt.date) -> int:
        """Position of ``d`` in the month (0 for the 1st)."""
        return (d - self.start).days

    def file_order(self) -> list[dt.date]:
        """Days in file order: the eve of the month, the month (with the strays of other years filed
        after its 15th), then the first day of the next month."""
        mid = STRAY_FILING_DAY
        return [self.eve, *self.days[:mid], *STRAY_DAYS, *self.days[mid:], self.next_start]


#: The paper's month.
CALIBRATED = MonthCalendar(CALIBRATED_YEAR, CALIBRATED_MONTH)
