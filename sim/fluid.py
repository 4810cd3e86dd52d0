"""Fluid (steady-state) bounds of the closed queueing network: how big must the fleet be?

In steady state every node must receive as many vehicles as it loses. Passenger
trips move vehicles at rate lambda_ij; the empty trips must make up the net
imbalance ``sum_j lambda_ji - lambda_ij`` of every node. The cheapest way to do
so is the min-cost flow (Pavone et al. 2012)

    min sum_ij d_ij r_ij  s.t.  sum_j (r_ij - r_ji) = sum_j (lambda_ji - lambda_ij),  r >= 0,

solved here as a linear program with HiGHS. By Little's law the vehicles busy
on average are ``sum_ij lambda_ij t_ij`` (occupied) plus ``sum_ij r_ij t_ij``
(empty): no policy can serve the demand in the long run with fewer vehicles,
and every policy must drive at least ``sum_ij d_ij r_ij`` empty miles per second.

Time bins (a demand model whose rates change between bins, :mod:`sim.scenario`).
The bound above is a steady state, and within a bin the rates are constant, so
each bin has its own bound, computed from its lambda_ij(b) (:func:`bin_bounds`).
The fleet must cover the busiest of them, the **peak bin's** bound: bins last an
hour, many times the trips' minutes, so the network comes close to each bin's
steady state, and at the peak the vehicles busy on average are that bin's
bound. That is the bound of a multi-bin model (:func:`fleet_bound`, what a fleet
of ``"1.25x"`` multiplies); it is a quasi-stationary bound (the transients
between bins are ignored), not a proof for bins shorter than the trips. The
bound of the length-weighted mean rate is reported beside it: it is lower than
the peak's, and a fleet sized by it would be short at the peak. Only the bins an
episode of ``horizon_s`` reaches count. With one bin all of this is the one
bound of the rate matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog


@dataclass(frozen=True)
class FluidBounds:
    arrivals_per_h: float
    occupied_vehicles: float       # sum lambda_ij t_ij: vehicles carrying passengers, on average
    rebalancing_vehicles: float    # sum r_ij t_ij under the cheapest rebalancing flow
    min_evmt_per_h: float          # sum d_ij r_ij * 3600: empty miles no policy can avoid
    min_rebalancing_trips_per_h: float

    @property
    def min_fleet(self) -> float:
        """Vehicles busy on average at the fluid optimum: a lower bound for a stable fleet."""
        return self.occupied_vehicles + self.rebalancing_vehicles

    def as_dict(self) -> dict:
        return {
            "arrivals_per_h": self.arrivals_per_h, "occupied_vehicles": self.occupied_vehicles,
            "rebalancing_vehicles": self.rebalancing_vehicles, "min_fleet": self.min_fleet,
            "min_evmt_per_h": self.min_evmt_per_h, "min_rebalancing_trips_per_h": self.min_rebalancing_trips_per_h,
        }


def min_rebalancing_flow(lam: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """The cheapest empty-vehicle flow r_ij (per second) balancing every node."""
    n = lam.shape[0]
    imbalance = lam.sum(axis=0) - lam.sum(axis=1)  # inflow - outflow of passenger trips
    a_eq = np.zeros((n, n * n))
    for i in range(n):
        a_eq[i, i * n : (i + 1) * n] += 1.0  # r_i. leaves i
        a_eq[i, i::n] -= 1.0                 # r_.i arrives at i
    c = cost.astype(float).ravel().copy()
    c[:: n + 1] = 0.0
    bounds = [(0.0, 0.0) if k % (n + 1) == 0 else (0.0, None) for k in range(n * n)]
    res = linprog(c, A_eq=a_eq, b_eq=imbalance, bounds=bounds, method="highs")
    if res.status != 0:  # the system is always feasible (complete graph); guard anyway
        raise RuntimeError(f"min-cost rebalancing flow failed: {res.message}")
    return res.x.reshape(n, n)


def fluid_bounds(lam: np.ndarray, tt: np.ndarray, dist: np.ndarray) -> FluidBounds:
    r = min_rebalancing_flow(lam, dist)
    return FluidBounds(
        arrivals_per_h=float(lam.sum() * 3600),
        occupied_vehicles=float((lam * tt).sum()),
        rebalancing_vehicles=float((r * tt).sum()),
        min_evmt_per_h=float((r * dist).sum() * 3600),
        min_rebalancing_trips_per_h=float(r.sum() * 3600),
    )


def bin_bounds(scenario, horizon_s: int | None = None) -> list[FluidBounds]:
    """The bound of each bin an episode of ``horizon_s`` steps reaches (all bins when None; one bin: one)."""
    starts = scenario.bin_offsets_s
    reached = len(starts) if horizon_s is None else max(1, int((starts < horizon_s).sum()))
    return [fluid_bounds(lam, scenario.tt, scenario.dist) for lam in scenario.rates[:reached]]


def fleet_bound(scenario, horizon_s: int | None = None) -> float:
    """The fleet a demand needs at least: the one bound, or with several bins the peak bin's (module docstring)."""
    if scenario.n_bins == 1:
        return fluid_bounds(scenario.lam, scenario.tt, scenario.dist).min_fleet
    return max(b.min_fleet for b in bin_bounds(scenario, horizon_s))


def binned_summary(scenario, horizon_s: int | None = None) -> dict | None:
    """The bound of a multi-bin model for metrics.json (None with one bin): the peak bin's ``min_fleet``,
    which bin that is, every bin's bound and the mean rate's."""
    if scenario.n_bins == 1:
        return None
    from common.contracts.demand_model import clock

    per_bin = bin_bounds(scenario, horizon_s)
    peak = max(range(len(per_bin)), key=lambda k: per_bin[k].min_fleet)
    return {
        "min_fleet": per_bin[peak].min_fleet,
        "peak_bin": peak,
        "mean_rate": fluid_bounds(scenario.lam, scenario.tt, scenario.dist).as_dict(),
        "bins": [{"start": clock(a), "end": clock(b), **bounds.as_dict()}
                 for (a, b), bounds in zip(scenario.bins, per_bin)],
    }
