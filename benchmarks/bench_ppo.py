"""How fast PPO learns: decisions per second of this learner and of the learner at a baseline commit, back to back.

    python benchmarks/bench_ppo.py [--json PATH] [--baseline 3852c89] [--iterations 12] [--rounds 3] [--fleet 1000]

Each learner trains one policy of the default run's settings (``params.yaml``'s ``ppo``, the fleet's
dispatch ratio, alpha) on the demand model ``--model-dir`` (``data/model``: run ``dvc repro demand``
first), one process at a time, one thread each, and reports what its training loop reports per
iteration: the decisions of the iteration's rollout over the wall time of rollout and update (the
validation every ``ppo.checkpoint_every`` iterations is outside it, in both). The first iterations
compile and warm up; the median of the others, over ``--rounds`` rounds in which the learners take
turns (a slow spell of a shared machine then falls on all of them), is the figure. The baseline is the project at
``--baseline``, checked out in a temporary git worktree (removed afterwards) and run from there, so
both run on this machine, on the same model, in one sitting. This learner is measured with the
default architecture (``ppo.architecture``) and with the paper's flat MLP (``mlp``).

Prints one line per learner and, with ``--json``, writes ``decisions_per_s`` (the default
architecture), ``decisions_per_s_mlp``, ``baseline_decisions_per_s``, ``ratio`` and ``ratio_mlp``
(each over the baseline), with the settings.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WARMUP = 2  # iterations that compile kernels and fill caches, left out of the median

# The baseline's training loop, as its own code runs it (sim.train at the baseline commit).
BASELINE_DRIVER = """
import dataclasses, sys
from pathlib import Path
import config
from sim.scenario import load_model_dir
from sim.train import resolve_config, spec_from_params, train
model_dir, fleet, n, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
params = config.load("params.yaml")
cfg = dataclasses.replace(resolve_config(params.ppo, fleet=fleet, fleet_spec=fleet), iterations=10**6, device="cpu")
sc = load_model_dir(model_dir, fleet=fleet)
train(sc, spec_from_params(params, fleet), cfg, Path(out), seed=0, log=lambda m: print(m, flush=True), stop_after=n)
"""

# This learner's loop (sim.ppo.algorithm), with the architecture given.
CURRENT_DRIVER = """
import dataclasses, sys
from pathlib import Path
from common.params import load
from sim.policies import PolicyConfig
from sim.policies.maxweight import MaxWeight
from sim.ppo.algorithm import train
from sim.ppo.settings import config_for, spec_for
from sim.scenario import load_model_dir
from sim.schema import TrainView
model_dir, fleet, n, out, arch = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
params = load(TrainView, "params.yaml")
cfg = dataclasses.replace(config_for(params.ppo, fleet, device="cpu"), iterations=10**6, architecture=arch)
sc = load_model_dir(model_dir, fleet=fleet)
train(sc, spec_for(params, fleet), cfg, Path(out), 0, baseline_policy=MaxWeight(sc, PolicyConfig(sim=params.sim)),
      log=lambda m: print(m, flush=True), stop_after=n)
"""

RATE = re.compile(r"(\d+) dec/s")


def measure(tree: Path, driver: str, args: list[str]) -> list[int]:
    """Run a learner's driver in ``tree``: its decisions per second of each iteration after the warm-up."""
    with tempfile.TemporaryDirectory(prefix="bench_ppo_") as out:
        r = subprocess.run([sys.executable, "-c", driver, *args[:3], out, *args[3:]], cwd=tree,
                           capture_output=True, text=True, env=_env(tree))
    if r.returncode != 0:
        sys.exit(f"error: the learner in {tree} failed:\n{r.stderr[-3000:]}")
    rates = [int(m.group(1)) for m in map(RATE.search, r.stdout.splitlines()) if m]
    if len(rates) <= WARMUP:
        sys.exit(f"error: the learner in {tree} reported {len(rates)} iterations; expected more than {WARMUP}")
    return rates[WARMUP:]


def summary(label: str, rounds: list[list[int]]) -> dict:
    kept = [r for rnd in rounds for r in rnd]
    figure = {"decisions_per_s": statistics.median(kept), "iterations": len(kept),
              "per_round": [statistics.median(r) for r in rounds], "per_iteration": kept}
    print(f"{label:<32} {figure['decisions_per_s']:8.0f} decisions/s (median of {len(kept)} iterations in "
          f"{len(rounds)} rounds; round medians {', '.join(f'{x:.0f}' for x in figure['per_round'])})", flush=True)
    return figure


def _env(tree: Path) -> dict:
    import os

    # One thread each: the default run trains two policies at once on two cores.
    return {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--baseline", default="3852c89", help="the commit to compare with (default 3852c89)")
    ap.add_argument("--iterations", type=int, default=12, help="iterations per learner and round, warm-up included")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of the learners in turn")
    ap.add_argument("--fleet", type=int, default=1000)
    ap.add_argument("--model-dir", type=Path, default=Path("data/model"))
    args = ap.parse_args()
    model = args.model_dir.resolve()
    if not (model / "model.json").exists():
        sys.exit(f"error: {args.model_dir}: no demand model (run `dvc repro demand` first)")
    sys.path.insert(0, str(REPO))
    from common.params import load
    from sim.schema import TrainView

    arch = load(TrainView, REPO / "params.yaml").ppo.resolved().architecture
    common = [str(model), str(args.fleet), str(args.iterations)]
    learners = {"baseline": None, "current": arch, "mlp": "mlp"}
    if arch == "mlp":
        del learners["mlp"]
    rounds: dict[str, list[list[int]]] = {k: [] for k in learners}
    worktree = Path(tempfile.mkdtemp(prefix="bench_ppo_baseline_"))
    try:
        subprocess.run(["git", "worktree", "add", "--detach", str(worktree), args.baseline], cwd=REPO, check=True,
                       capture_output=True)
        # The learners take turns, round after round, so that a slow spell of the machine falls on all of them.
        for r in range(args.rounds):
            for key, which in learners.items():
                if which is None:
                    rates = measure(worktree, BASELINE_DRIVER, common)
                else:
                    rates = measure(REPO, CURRENT_DRIVER, [*common, which])
                rounds[key].append(rates)
                print(f"round {r + 1}: {key:<8} {statistics.median(rates):8.0f} decisions/s", flush=True)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(worktree)], cwd=REPO, capture_output=True)
        shutil.rmtree(worktree, ignore_errors=True)
    base = summary(f"baseline {args.baseline} (mlp)", rounds["baseline"])
    current = summary(f"this learner ({arch})", rounds["current"])
    mlp = current if arch == "mlp" else summary("this learner (mlp)", rounds["mlp"])
    out = {
        "decisions_per_s": current["decisions_per_s"], "architecture": arch,
        "decisions_per_s_mlp": mlp["decisions_per_s"],
        "baseline_decisions_per_s": base["decisions_per_s"], "baseline": args.baseline,
        "ratio": current["decisions_per_s"] / base["decisions_per_s"],
        "ratio_mlp": mlp["decisions_per_s"] / base["decisions_per_s"],
        "fleet": args.fleet, "iterations": args.iterations, "rounds": args.rounds, "warmup": WARMUP,
        "runs": {"baseline": base, "current": current, "mlp": mlp},
    }
    print(f"ratio {out['ratio']:.2f} ({arch}), ratio_mlp {out['ratio_mlp']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
