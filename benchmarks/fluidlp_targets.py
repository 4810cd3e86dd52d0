"""Which targets FluidLP should aim for: its three readings side by side on the test episodes.

FluidLP (sim/policies/fluidlp.py) shares the system's excess vehicles out by station weights w_i:
``arrivals`` (each station's passenger departures), ``fluid`` (its vehicle departures at the fluid
optimum) or ``even`` (Pavone et al.'s 1/n). This script runs each reading, with MaxWeight and
CostSensitive beside them, on the evaluation's own Poisson test episodes (``eval.seed``, episodes
0 .. ``eval.episodes`` - 1, the same passengers for every policy) at each fleet of ``eval.fleets``,
and prints the mean wait and empty miles, with the mean cost of a decision.

Usage (after the demand stage)::

    python benchmarks/fluidlp_targets.py [--model-dir data/model] [--fleets 1000 600] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.params import load  # noqa: E402
from sim import fleets as fleets_mod  # noqa: E402
from sim.evaluation.running import EvalSpec, evaluate  # noqa: E402
from sim.policies import PolicyConfig  # noqa: E402
from sim.policies.fluidlp import READINGS, FluidLP  # noqa: E402
from sim.policies.registry import make_policy  # noqa: E402
from sim.scenario import load_model_dir  # noqa: E402
from sim.schema import EvaluateView  # noqa: E402


def factories(config: PolicyConfig) -> dict:
    out = {name: (lambda sc, name=name: make_policy(name, sc, config)) for name in ("MaxWeight", "CostSensitive")}
    for reading in READINGS:
        cls = type(f"FluidLP_{reading}", (FluidLP,), {"reading": reading})
        out[f"FluidLP ({reading})"] = lambda sc, cls=cls: cls(sc, config)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-dir", type=Path, default=Path("data/model"))
    ap.add_argument("--fleets", type=fleets_mod.arg, nargs="+", default=None, help="default: eval.fleets")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    params = load(EvaluateView)
    spec = EvalSpec.from_params(params)
    base = load_model_dir(args.model_dir)
    sizes = fleets_mod.resolve(args.fleets or list(params.eval.fleets), base, spec.horizon_s)
    runs = evaluate(base, list(sizes.values()), factories(PolicyConfig(sim=params.sim)), spec, log=lambda *_: None)
    rows = []
    print(f"{base.n} zones, {spec.episodes} test episodes per fleet")
    print(f"{'fleet':>6} {'policy':<22} {'wait min':>9} {'EVMT mi':>9} {'ms/decision':>12}")
    for r in runs:
        row = {"fleet": r.fleet, "policy": r.policy,
               "avg_wait_min": float(np.mean([e.avg_wait_min for e in r.results])),
               "evmt_miles": float(np.mean([e.evmt_miles for e in r.results])),
               "ms_per_decision_incl_simulation": 1e3 * r.wall_s / max(r.decisions, 1)}
        rows.append(row)
        print(f"{row['fleet']:>6} {row['policy']:<22} {row['avg_wait_min']:9.3f} {row['evmt_miles']:9.0f} "
              f"{row['ms_per_decision_incl_simulation']:12.3f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
