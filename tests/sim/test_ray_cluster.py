"""The stages on a Ray cluster of two nodes (``ray.cluster_utils.Cluster``: a head and a worker node of one
CPU each, on this machine): ``train`` and ``evaluate`` of the smoke profile joined to it through
``ray.address`` write the bytes of a run without a cluster, their tasks each in a folder of their own with
the files shipped to and from them (sim.fanout.Files), also when the worker node dies during training."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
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


def _workspace(ws: Path, model: Path, address: str | None, **changes) -> list[list[str]]:
    """Workspace ``ws`` with the demand model at ``data/model`` and its params; the train and evaluate
    commands, on the cluster at ``address`` or in one process, every path relative to the workspace."""
    shutil.copytree(model, ws / "data" / "model")
    P.write(ws / "params.yaml", CHANGES | changes, ray__workers=2 if address else 1, ray__address=address)
    return [[sys.executable, "-m", "sim.train", "--params", "params.yaml", "--out", "models/ppo", "--live-dir", "live"],
            [sys.executable, "-m", "sim.evaluate", "--params", "params.yaml", "--out", "results", "--models-dir",
             "models"]]


ENV = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"PYTHONPATH": str(REPO)}


def _stages(model: Path, ws: Path, address: str | None) -> subprocess.CompletedProcess:
    """train, then evaluate, into workspace ``ws``."""
    script = " && ".join(" ".join(cmd) for cmd in _workspace(ws, model, address))
    return subprocess.run(["bash", "-c", script], cwd=ws, env=ENV, capture_output=True, text=True, check=False)


def _same_outputs(alone: Path, joined: Path) -> None:
    """Every file of the policies, their logs and the evaluation, byte for byte (no wall time in them)."""
    want = _digests(alone, "models/ppo", "live", "results")
    assert any(k.endswith("policy.pt") for k in want) and _digests(joined, "models/ppo", "live", "results") == want
    assert not list((joined / "models" / ".training").rglob("*.run-*"))  # nothing half-trained left behind


def test_train_and_evaluate_on_a_two_node_cluster_write_the_bytes_of_a_run_without_one(tmp_path):
    from ray.cluster_utils import Cluster

    model = write_model_dir(random_scenario(11, n=4, rate=0.3, max_tt=300).with_fleet(60), tmp_path / "model")
    alone = tmp_path / "alone"
    ran = _stages(model, alone, None)
    assert ran.returncode == 0, ran.stderr[-3000:]
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        joined = tmp_path / "joined"
        ran = _stages(model, joined, cluster.address)
        assert ran.returncode == 0, ran.stderr[-3000:]
        # The tasks get their files shipped at workspace paths: a path outside the workspace is refused.
        away = subprocess.run(_workspace(tmp_path / "away", model, cluster.address)[0] + ["--model-dir", str(model)],
                              cwd=tmp_path / "away", env=ENV, capture_output=True, text=True)
        assert away.returncode != 0 and "Traceback" not in away.stderr, away.stderr[-3000:]
        assert f"ray: {model}: a path outside the workspace" in away.stderr
        # A stage without ray.address starts a Ray of its own beside a cluster running on this machine.
        code = ("from sim import fanout; from tests.fanout_tasks import square_plus\n"
                "assert [r for r, _ in fanout.run(square_plus, [1, 2, 3], workers=2, shared=1)] == [2, 5, 10]\n")
        env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"PYTHONPATH": str(REPO)}
        local = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True)
        assert local.returncode == 0, local.stderr[-3000:]
    finally:
        cluster.shutdown()
    _same_outputs(alone, joined)
    assert len(list((joined / "models/.training/ppo/fleet_60").glob("seed_*.clock-*.tsv"))) == 2  # clocks came back


def test_a_worker_node_lost_during_training_and_the_stage_still_writes_the_same_bytes(tmp_path):
    """The worker node is removed (its raylet and workers killed) while it trains one of the two seeds:
    Ray retries that task on the head node, from the files shipped with it, and the stage ends as without
    a cluster."""
    from ray.cluster_utils import Cluster

    model = write_model_dir(random_scenario(12, n=4, rate=0.3, max_tt=300).with_fleet(60), tmp_path / "model")
    longer = {"ppo.profiles.smoke.iterations": 30}
    alone = tmp_path / "alone"
    for cmd in _workspace(alone, model, None, **longer):
        subprocess.run(cmd, cwd=alone, env=ENV, check=True, capture_output=True)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        worker = cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        joined = tmp_path / "joined"
        train, evaluate = _workspace(joined, model, cluster.address, **longer)
        log = open(tmp_path / "train.log", "w+")
        stage = subprocess.Popen(train, cwd=joined, env=ENV, stdout=log, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 300
        while "it    2/30" not in (tmp_path / "train.log").read_text():  # both seeds' tasks are running
            assert stage.poll() is None and time.monotonic() < deadline, (tmp_path / "train.log").read_text()[-3000:]
            time.sleep(0.2)
        cluster.remove_node(worker, allow_graceful=False)
        assert stage.wait(timeout=600) == 0, (tmp_path / "train.log").read_text()[-3000:]
        ran = subprocess.run(evaluate, cwd=joined, env=ENV, capture_output=True, text=True)
        assert ran.returncode == 0, ran.stderr[-3000:]
    finally:
        cluster.shutdown()
    _same_outputs(alone, joined)
