"""Fleet sizes given as vehicles or relative to the fluid bound (``eval.fleets: [1000, "1.25x"]``).

A relative size ``"<f>x"`` means f times the fluid bound of the demand model
(:attr:`sim.fluid.FluidBounds.min_fleet`, the vehicles busy on average at the
fluid optimum), rounded up to whole vehicles: the natural unit when the network
changes (20 zones need about 530 vehicles, the whole of Manhattan several
thousand). The stages resolve the sizes once, from the model they run on, and
everything after (model folders ``fleet_<m>``, metrics keys) uses the absolute
numbers; ``evaluate`` records which size each one came from. With time bins the
bound is the peak bin's (:func:`sim.fluid.fleet_bound`): ``"1.25x"`` is 1.25 times what
the busiest bin an episode reaches needs.
"""

from __future__ import annotations

import math
import re

from common.errors import UserError
from sim.schema import FLEET_CAP_REASON, MAX_FLEET

RELATIVE = re.compile(r"^(?P<factor>\d+(?:\.\d+)?)x$")


def arg(text: str) -> int | str:
    """A ``--fleets`` entry on a command line: a number of vehicles, or a relative size ("1.25x")."""
    return int(text) if text.isdigit() else text


def factor(spec: int | str) -> float | None:
    """The factor of a relative size (``"1.25x"`` -> 1.25), None for a number of vehicles."""
    if isinstance(spec, str) and (m := RELATIVE.match(spec)):
        return float(m["factor"])
    return None


def resolve(specs: list[int | str], scenario, horizon_s: int | None = None) -> dict[int | str, int]:
    """{spec: vehicles} for the sizes in ``specs``, relative ones from ``scenario``'s fluid bound
    (with time bins: the peak bin's among those an episode of ``horizon_s`` reaches, all when None)."""
    bound = None
    out: dict[int | str, int] = {}
    for spec in specs:
        f = factor(spec)
        if f is None:
            out[spec] = int(spec)
            continue
        if bound is None:
            from sim.fluid import fleet_bound

            bound = fleet_bound(scenario, horizon_s)
        if f * bound < 1:  # rounding it up to one vehicle would run a fleet nobody asked for
            raise UserError(f"eval.fleets: {spec!r} gives {f * bound:.3g} vehicles ({f:g} times the fluid bound of "
                            f"{bound:.1f}); a relative fleet must give at least one vehicle (a factor of at least "
                            f"{1 / bound:.3g}x here)")
        out[spec] = math.ceil(f * bound - 1e-9)  # 1e-9: 1.0x of a whole bound stays that bound
        if out[spec] > MAX_FLEET:
            raise UserError(f"eval.fleets: {spec!r} gives {out[spec]:,} vehicles ({f:g} times the fluid bound of "
                            f"{bound:.1f}); {FLEET_CAP_REASON}")
    values = list(out.values())
    if len(set(values)) != len(values):
        raise UserError(f"eval.fleets: {list(specs)} give the same fleet twice ({values} vehicles)")
    return out
