"""``python -m config [PATH] [--resolved]``: check a params file whole, policy names included.

``--resolved`` also prints, as JSON, every training job the ``train`` and ``sweep`` stages would run
with these params (:mod:`sim.ppo.jobs`, the functions the stages call): fleet, seed, alpha, where it
starts and every PPO and env setting, iterations included. A fleet given relative to the fluid bound
("1.25x") shows its vehicles once the demand model (``data/model``) exists.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from common.errors import run_main
from common.params import PARAMS_FILE
from config import load


def resolved(path: Path) -> dict:
    from common.params import load as load_view
    from sim.ppo.jobs import describe, sweep_jobs, train_jobs
    from sim.schema import SweepView, TrainView

    train = train_jobs(load_view(TrainView, path), need_model=False)
    sweep = sweep_jobs(load_view(SweepView, path), need_model=False)
    return {"params": str(path), "train": [describe(j) for j in train], "sweep": [describe(j) for j in sweep]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m config", description=__doc__.split("\n\n")[0])
    ap.add_argument("path", nargs="?", type=Path, default=PARAMS_FILE)
    ap.add_argument("--resolved", action="store_true", help="print every training job with its settings (JSON)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    params = load(args.path)
    from sim.policies.registry import check_names

    check_names(params.eval.policies, f"{args.path}: 'eval.policies'")
    if args.resolved:
        print(json.dumps(resolved(args.path), indent=2))
    else:
        print(f"{args.path}: ok")


if __name__ == "__main__":
    run_main(main, lock=False)
