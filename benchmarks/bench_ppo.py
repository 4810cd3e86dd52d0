"""How fast PPO learns: decisions per second of this learner and of the learner at a baseline commit, interleaved.

    python benchmarks/bench_ppo.py [--json PATH] [--baseline 3852c89] [--iterations 30] [--fleet 1000]

Each learner trains one policy of the default run's settings (``params.yaml``'s ``ppo``, the fleet's
dispatch ratio, alpha) on the demand model ``--model-dir`` (``data/model``: run ``dvc repro demand``
first), one thread each, and reports what its training loop reports per iteration: the decisions of
the iteration's rollout over the wall time of rollout and update (the validation every
``ppo.checkpoint_every`` iterations is outside it, in both). The baseline is the project at
``--baseline``, checked out in a temporary git worktree (removed afterwards) and run from there; this
learner runs with the default architecture (``ppo.architecture``) and with the paper's flat MLP
(``mlp``).

The learners run side by side as three processes, but only one computes at a time: each waits after
every iteration until this script lets it go on, and the script lets them take turns iteration by
iteration. Each round of three iterations takes about a second, so a slow spell of a shared machine
falls on all of them alike. The first iterations compile and warm up and are left out; the figure of
a learner is the median of its other iterations, and ``ratio`` is the median of this learner's over the
baseline's. The best iteration of each (the least disturbed, as ``timeit`` takes the minimum) is given
beside it as ``ratio_best``.

Prints one line per learner and, with ``--json``, writes ``decisions_per_s`` (the default
architecture), ``decisions_per_s_mlp``, ``baseline_decisions_per_s``, ``ratio`` and ``ratio_mlp``
(each over the baseline, medians), ``ratio_best`` and ``ratio_mlp_best``, with the settings.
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
WARMUP = 3  # iterations that compile kernels and fill caches, left out of the median

# Both drivers print each log line and, after an iteration's (it names its rate), wait for a line on
# stdin before going on: the turns of the learners (module docstring).
TURNS = """
import re, sys
def log(m, _rate=re.compile(r"\\d+ dec/s")):
    print(m, flush=True)
    if _rate.search(m):
        sys.stdin.readline()
"""

# The baseline's training loop, as its own code runs it (sim.train at the baseline commit).
BASELINE_DRIVER = TURNS + """
import dataclasses
from pathlib import Path
import config
from sim.scenario import load_model_dir
from sim.train import resolve_config, spec_from_params, train
model_dir, fleet, n, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
params = config.load("params.yaml")
cfg = dataclasses.replace(resolve_config(params.ppo, fleet=fleet, fleet_spec=fleet), iterations=10**6, device="cpu")
sc = load_model_dir(model_dir, fleet=fleet)
train(sc, spec_from_params(params, fleet), cfg, Path(out), seed=0, log=log, stop_after=n)
"""

# This learner's loop (sim.ppo.algorithm), with the architecture given.
CURRENT_DRIVER = TURNS + """
import dataclasses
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
      log=log, stop_after=n)
"""

RATE = re.compile(r"(\d+) dec/s")


class Learner:
    """One learner's training process, which waits after each iteration until it is told to go on."""

    def __init__(self, tree: Path, driver: str, args: list[str], out: str):
        self.tree = tree
        self.err = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe: a full pipe would stop the learner
        self.proc = subprocess.Popen([sys.executable, "-c", driver, *args[:3], out, *args[3:]], cwd=tree,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.err,
                                     text=True, env=_env(tree))
        self.started = False

    def iteration(self) -> int:
        """Let the learner run its next iteration; its decisions per second."""
        if self.started:
            self.proc.stdin.write("\n")
            self.proc.stdin.flush()
        self.started = True
        for line in self.proc.stdout:
            m = RATE.search(line)
            if m:
                return int(m.group(1))
        self.proc.wait()
        self.err.seek(0)
        err = self.err.read()
        sys.exit(f"error: the learner in {self.tree} stopped before its iteration:\n{err[-3000:]}")

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait()
        self.err.close()


def summary(label: str, rates: list[int]) -> dict:
    figure = {"decisions_per_s": statistics.median(rates), "best_decisions_per_s": max(rates),
              "iterations": len(rates), "per_iteration": rates}
    print(f"{label:<32} {figure['decisions_per_s']:8.0f} decisions/s (median of {len(rates)} iterations; "
          f"best {figure['best_decisions_per_s']:.0f})", flush=True)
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
    ap.add_argument("--iterations", type=int, default=30, help="iterations per learner, warm-up included")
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
    if args.iterations <= WARMUP:
        sys.exit(f"error: --iterations must exceed the {WARMUP} warm-up iterations")
    rates: dict[str, list[int]] = {k: [] for k in learners}
    worktree = Path(tempfile.mkdtemp(prefix="bench_ppo_baseline_"))
    outs = tempfile.TemporaryDirectory(prefix="bench_ppo_")
    running: dict[str, Learner] = {}
    try:
        subprocess.run(["git", "worktree", "add", "--detach", str(worktree), args.baseline], cwd=REPO, check=True,
                       capture_output=True)
        for key, which in learners.items():
            out = str(Path(outs.name) / key)
            running[key] = (Learner(worktree, BASELINE_DRIVER, common, out) if which is None
                            else Learner(REPO, CURRENT_DRIVER, [*common, which], out))
        for it in range(args.iterations):  # the learners take turns, iteration by iteration
            for key, learner in running.items():
                rates[key].append(learner.iteration())
            if (it + 1) % 10 == 0:
                print(f"iteration {it + 1}: " + ", ".join(f"{k} {rates[k][-1]}" for k in running), flush=True)
    finally:
        for learner in running.values():
            learner.close()
        outs.cleanup()
        subprocess.run(["git", "worktree", "remove", "--force", str(worktree)], cwd=REPO, capture_output=True)
        shutil.rmtree(worktree, ignore_errors=True)
    rates = {k: v[WARMUP:] for k, v in rates.items()}
    base = summary(f"baseline {args.baseline} (mlp)", rates["baseline"])
    current = summary(f"this learner ({arch})", rates["current"])
    mlp = current if arch == "mlp" else summary("this learner (mlp)", rates["mlp"])
    out = {
        "decisions_per_s": current["decisions_per_s"], "architecture": arch,
        "decisions_per_s_mlp": mlp["decisions_per_s"],
        "baseline_decisions_per_s": base["decisions_per_s"], "baseline": args.baseline,
        "ratio": current["decisions_per_s"] / base["decisions_per_s"],
        "ratio_mlp": mlp["decisions_per_s"] / base["decisions_per_s"],
        "ratio_best": current["best_decisions_per_s"] / base["best_decisions_per_s"],
        "ratio_mlp_best": mlp["best_decisions_per_s"] / base["best_decisions_per_s"],
        "fleet": args.fleet, "iterations": args.iterations, "warmup": WARMUP,
        "runs": {"baseline": base, "current": current, "mlp": mlp},
    }
    print(f"ratio {out['ratio']:.2f} ({arch}), ratio_mlp {out['ratio_mlp']:.2f} (medians); best iterations: "
          f"{out['ratio_best']:.2f}, {out['ratio_mlp_best']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
