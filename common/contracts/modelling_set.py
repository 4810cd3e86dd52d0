"""What the modelling set is: the service whose trips it holds and the arrival clock of its ``pickup``.

``clean`` writes these fields into ``results/clean/funnel.json`` (:func:`fields`), and ``demand`` reads
them from there (:func:`of`) and writes the same fields into ``model.json``, so a demand model names the
trips and the clock it was fitted on. The default, yellow taxis at their pickups (the paper's), writes
no field at all: the paper's run writes the files it always wrote, and a document without them is the
default.

``layouts`` (HVFHV only): each month's layout of the High Volume FHV records (``7-column``, the 2019
one, or ``24-column``), by ``YYYY-MM``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from common.errors import UserError

SERVICES = ("yellow", "fhvhv")
CLOCKS = ("pickup", "request")  # demand.arrival_time
KEYS = ("service", "arrival_time", "layouts")


@dataclass(frozen=True)
class Provenance:
    service: str = "yellow"
    arrival_time: str = "pickup"
    layouts: dict[str, str] = field(default_factory=dict)


DEFAULT = Provenance()


def fields(p: Provenance) -> dict:
    """The document's fields for ``p``: none for the default."""
    if p == DEFAULT:
        return {}
    return {"service": p.service, "arrival_time": p.arrival_time, "layouts": dict(p.layouts)}


def of(doc: dict, where: object = "document") -> Provenance:
    """The provenance a document (the funnel, ``model.json``'s info) records; the default where it records none."""
    p = Provenance(doc.get("service", DEFAULT.service), doc.get("arrival_time", DEFAULT.arrival_time),
                   doc.get("layouts", {}))
    if p.service not in SERVICES or p.arrival_time not in CLOCKS or not isinstance(p.layouts, dict):
        raise UserError(f"{where}: service {p.service!r}, arrival_time {p.arrival_time!r}, layouts {p.layouts!r}; "
                        f"expected a service of {SERVICES}, a clock of {CLOCKS} and layouts by month (rerun clean)")
    return p
