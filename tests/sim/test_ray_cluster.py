"""The stages on a Ray cluster of two nodes (``ray.cluster_utils.Cluster``: a head and a worker node of one
CPU each, on this machine): ``train`` and ``evaluate`` of the smoke profile joined to it through
``ray.address`` write the bytes of a run without a cluster."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim.scenario import write_model_dir
from tests import params as P
from tests.helpers import REPO
from tests.scenarios import random_scenario

pytestmark = pytest.mark.slow

CHANGES = {"eval.fleets": [60], "eval.episodes": 1, "eval.policies": ["PPO", "MaxWeight"],
           "sim.horizon_s": 1000, "sim.neighbors": 2, "sim.obs_due_intervals": 2, "sim.dispatch_ratio": 0.5,
           "ppo.profile": "smoke", "ppo.profiles.smoke.iterations": 3, "ppo.profiles.smoke.seeds": 2}


def _digests(root: Path, *names: str) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for name in names for p in sorted((root / name).rglob("*")) if p.is_file()}


def _stages(tmp: Path, model: Path, ws: Path, address: str | None) -> subprocess.CompletedProcess:
    """train, then evaluate, into workspace ``ws``: on the cluster at ``address``, or in one process."""
    params = P.write(ws / "params.yaml", CHANGES, ray__workers=2 if address else 1, ray__address=address)
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"PYTHONPATH": str(REPO)}
    script = " && ".join([
        f"{sys.executable} -m sim.train --params {params} --model-dir {model} --out models/ppo --live-dir live",
        f"{sys.executable} -m sim.evaluate --params {params} --model-dir {model} --out results --models-dir models",
    ])
    return subprocess.run(["bash", "-c", script], cwd=ws, env=env, capture_output=True, text=True, check=False)


def test_train_and_evaluate_on_a_two_node_cluster_write_the_bytes_of_a_run_without_one(tmp_path):
    from ray.cluster_utils import Cluster

    model = write_model_dir(random_scenario(11, n=4, rate=0.3, max_tt=300).with_fleet(60), tmp_path / "model")
    alone = tmp_path / "alone"
    alone.mkdir()
    ran = _stages(tmp_path, model, alone, None)
    assert ran.returncode == 0, ran.stderr[-3000:]
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        joined = tmp_path / "joined"
        joined.mkdir()
        ran = _stages(tmp_path, model, joined, cluster.address)
        assert ran.returncode == 0, ran.stderr[-3000:]
        # A stage without ray.address starts a Ray of its own beside a cluster running on this machine.
        code = ("from sim import fanout; from tests.fanout_tasks import square_plus\n"
                "assert [r for r, _ in fanout.run(square_plus, [1, 2, 3], workers=2, shared=1)] == [2, 5, 10]\n")
        env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"PYTHONPATH": str(REPO)}
        local = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True)
        assert local.returncode == 0, local.stderr[-3000:]
    finally:
        cluster.shutdown()
    weights = [k for k in _digests(alone, "models") if k.endswith(("policy.pt", "config.json"))]
    assert weights and {k: _digests(alone, "models")[k] for k in weights} == \
        {k: _digests(joined, "models")[k] for k in weights}
    for name in ("metrics.json", "episodes.csv", "sample_paths.npz"):
        assert (alone / "results" / name).read_bytes() == (joined / "results" / name).read_bytes(), name
