"""Stage ``readings``: every reading of BackPressure on the paper's own test episode (``python -m sim.readings``).

The paper's statement of Mirror BackPressure leaves open who pulls, the shape of the score function f
and its scale (:mod:`sim.policies.backpressure`); this stage runs each combination of :data:`READINGS`
at every fleet of ``eval.fleets`` on the paper's episode (46,377 arrivals, the authors' draws), so the
results report can rank them by how close they come to the paper's BackPressure rows. Output:
:mod:`common.contracts.readings`.
"""

from __future__ import annotations

import sys

from common.contracts import readings as contract
from common.contracts.readings import KEYS
from common.errors import run_main
from common.io import atomic_outputs, metric, prepare_outputs
from common.params import load
from common.paths import MODEL_DIR
from sim.policies.backpressure import PULLS, SHAPES
from sim.schema import ReadingsView

BETAS = (0.1, 0.25, 0.4, 0.5, 1.0, 2.0)  # miles: around the shortest distances of the paper's network


def label(pull: str, f: str, beta: float) -> str:
    return f"{pull}, {f}, beta={beta:g} mi"


#: The readings compared with the paper: who pulls x the shape of f x its scale (miles).
READINGS: tuple[dict, ...] = tuple(
    {"backpressure_pull": pull, "backpressure_f": f, "backpressure_scale_miles": float(beta),
     "label": label(pull, f, beta)} for pull in PULLS for f in SHAPES for beta in BETAS)


def run(scenario, fleets: list[int], sim) -> list[dict]:
    from sim.arrivals import paper_episode
    from sim.policies import PolicyConfig
    from sim.policies.backpressure import BackPressure
    from sim.runner import run_episodes

    arrivals = [paper_episode(scenario, sim.horizon_s)]
    out = []
    for reading in READINGS:
        cfg = PolicyConfig(sim=sim.model_copy(update={k: reading[k] for k in KEYS}))
        by_fleet = {}
        for fleet in fleets:
            sc = scenario.with_fleet(fleet)
            (res,) = run_episodes(sc, BackPressure(sc, cfg), arrivals, sim.horizon_s, sim.rebalance_interval)
            by_fleet[str(fleet)] = {"avg_wait_min": metric(res.avg_wait_min), "rebalance_trips": res.rebalance_trips,
                                    "avg_evmt_per_trip": metric(res.avg_evmt_per_trip)}
        out.append({**reading, "fleets": by_fleet})
    return out


def main() -> None:
    from sim import fleets as fleets_mod
    from sim.scenario import load_model_dir

    params = load(ReadingsView)
    scenario = load_model_dir(MODEL_DIR)
    scenario.check_horizon(params.sim.horizon_s)
    fleets = list(fleets_mod.resolve(list(params.eval.fleets), scenario, params.sim.horizon_s).values())
    prepare_outputs(contract.OUT)
    readings = run(scenario, fleets, params.sim)
    with atomic_outputs(contract.OUT) as (tmp,):
        contract.write(tmp, readings, {k: getattr(params.sim, k) for k in KEYS})
    print(f"wrote {contract.OUT}: {len(readings)} readings at fleets {', '.join(map(str, fleets))}", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
