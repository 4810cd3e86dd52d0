"""What the recorded trip times change: the benchmark policies on the replayed held-out days, with
passengers riding t_ij (``eval.replay_trip_time: model``) and riding their recorded trip times
(``recorded``), side by side.

    python benchmarks/replay_trip_times.py [--model-dir data/model] [--fleets 1000 600]

Prints, per fleet and reading, each policy's average wait (min) and EVMT (mi) over the replay
episodes, and the mean recorded and model trip time of the replayed passengers. It reads the
demand model a ``dvc repro`` wrote (its ``recorded_trips.parquet``); it is not a test.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.params import load  # noqa: E402
from common.paths import MODEL_DIR  # noqa: E402
from sim.policies import PolicyConfig  # noqa: E402
from sim.schema import ReadingsView  # noqa: E402
from sim.policies.registry import BENCHMARKS, make_policy  # noqa: E402
from sim.replay import evaluation_episodes  # noqa: E402
from sim.runner import run_episodes  # noqa: E402
from sim.scenario import load_model_dir  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model-dir", type=Path, default=MODEL_DIR)
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--fleets", type=int, nargs="+", default=[1000, 600])
    args = ap.parse_args()
    sp = load(ReadingsView, args.params).sim
    config = PolicyConfig(sim=sp)
    for fleet in args.fleets:
        scenario = load_model_dir(args.model_dir, fleet=fleet)
        for reading in ("model", "recorded"):
            arrivals, info = evaluation_episodes(args.model_dir, scenario, sp.horizon_s, sp.patience_s, reading)
            cells = []
            for name in BENCHMARKS:
                res = run_episodes(scenario, make_policy(name, scenario, config), arrivals, sp.horizon_s,
                                   sp.rebalance_interval)
                cells.append(f"{name} {np.mean([r.avg_wait_min for r in res]):.2f} min "
                             f"{np.mean([r.evmt_miles for r in res]):,.0f} mi")
            ride = info.get("trip_time_s")
            times = f" (recorded {ride['recorded_mean']:.0f} s, model {ride['model_mean']:.0f} s)" if ride else ""
            print(f"fleet {fleet}, {reading} trip times{times}, {len(arrivals)} episodes: " + "; ".join(cells))


if __name__ == "__main__":
    main()
