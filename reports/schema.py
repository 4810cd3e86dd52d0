"""Schema of the params section the report stages own (report), and each report stage's view of the file.

The values are in ``params.yaml`` only: no field here has a default. Everything else a report shows
it reads from the outputs of the stages before it, not from their params.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from common.params import Section, StageParams


# ------------------------------------------------------------------------- report
class ReportParams(Section):
    qq_zones: list[Annotated[int, Field(ge=1, le=265)]]  # the zones whose QQ plots the fits report shows


class ReportView(StageParams):
    report: ReportParams
