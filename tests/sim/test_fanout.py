"""The Ray fan-out (sim/fanout.py): same results as in one process, errors as themselves, and a
training task whose worker is killed is retried and ends with the weights of an unbroken run."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from common.errors import UserError
from sim import fanout
from sim.ppo.checkpoint import load as load_checkpoint
from sim.scenario import write_model_dir
from tests import params as P
from tests.fanout_tasks import fail_on_three, square_plus
from tests.helpers import REPO
from tests.scenarios import random_scenario

pytestmark = pytest.mark.slow


def test_no_ray_for_one_worker_or_one_task():
    code = ("import sys; from sim import fanout; from tests.fanout_tasks import square_plus\n"
            "assert [r for r, _ in fanout.run(square_plus, [1, 2, 3], workers=1, shared=1)] == [2, 5, 10]\n"
            "assert [r for r, _ in fanout.run(square_plus, [4], workers=8, shared=0)] == [16]\n"
            "with fanout.session(workers=1):\n    pass\n"
            "assert 'ray' not in sys.modules, 'Ray was imported'\n")
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_ray_tasks_give_the_in_process_results_in_order_and_raise_the_tasks_own_error():
    items = list(range(6))
    local = fanout.run(square_plus, items, workers=1, shared=7)
    with fanout.session(workers=2):
        remote = fanout.run(square_plus, items, workers=2, shared=7)
        assert [r for r, _ in remote] == [r for r, _ in local] == [i * i + 7 for i in items]
        assert {pid for _, pid in remote} != {os.getpid()}  # they did run in Ray's workers
        with pytest.raises(UserError, match="item 3 is not allowed"):
            fanout.run(fail_on_three, [1, 2, 3, 4], workers=2)


@pytest.mark.parametrize("address, env, message", [
    ("127.0.0.1:1", None, r"ray.address '127.0.0.1:1': no Ray cluster answers there"),
    (None, "127.0.0.1:1", r"RAY_ADDRESS '127.0.0.1:1': no Ray cluster answers there"),
    ("ray://127.0.0.1:1", None, r"ray.address 'ray://127.0.0.1:1': (Ray's client is not installed|no Ray cluster)"),
    ("head-without-port", None, r"expected auto, host:port or ray://host:port"),
])
def test_a_cluster_that_cannot_be_joined_is_refused_in_one_line_and_at_once(address, env, message, monkeypatch):
    """An address nothing answers at used to hang the stage for minutes (and a stale RAY_ADDRESS ignored
    SIGTERM); now it is one UserError within the connect timeout, naming where the address came from."""
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    if env:
        monkeypatch.setenv("RAY_ADDRESS", env)
    for workers in (2, 1):  # a cluster named is joined even with one worker (a stale RAY_ADDRESS used to hang it)
        t0 = time.monotonic()
        with pytest.raises(UserError, match=message):
            fanout.run(square_plus, [1, 2], workers=workers, address=address, shared=0)
        assert time.monotonic() - t0 < fanout.CONNECT_TIMEOUT_S + 5


@pytest.mark.parametrize("reply", [b"", b"HTTP/1.0 200 OK\r\n\r\nnot ray\n"], ids=["silent", "http"])
def test_a_port_that_answers_but_is_not_ray_is_refused_in_one_line_within_30_s(reply):
    """Ray's own join retried such a port for minutes (past 200 s, its C++ client deaf to SIGTERM meanwhile)."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    held = []

    def serve():
        with contextlib.suppress(OSError):
            while True:
                conn, _ = server.accept()
                held.append(conn)  # open, never closed: a server that answers and then says nothing
                with contextlib.suppress(OSError):
                    conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    code = ("from common.errors import run_main; from sim import fanout; from tests.fanout_tasks import square_plus\n"
            f"run_main(lambda: fanout.run(square_plus, [1, 2], workers=2, address='127.0.0.1:{port}', shared=0),"
            " lock=False)\n")
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    t0 = time.monotonic()
    try:
        proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=30, check=False)
    finally:
        server.close()
        for conn in held:
            conn.close()
    assert time.monotonic() - t0 < 30
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr[-2000:]
    assert f"ray.address '127.0.0.1:{port}': something answers there but not Ray" in errors[0]
    assert "GCS port" in errors[0] and "ray status" in errors[0]


def test_sigterm_while_ray_tasks_run_ends_the_stage_in_one_line_with_status_143(tmp_path):
    """Ray's driver caught SIGTERM with a C handler that printed a stack and aborted (status -6)."""
    code = ("import sys; from common.errors import run_main; from sim import fanout\n"
            "from tests.fanout_tasks import mark_then_sleep\n"
            "run_main(lambda: fanout.run(mark_then_sleep, [1, 2], workers=2, shared=sys.argv[1]), lock=False)\n")
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], cwd=REPO, env=env, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 120
        while len(list(tmp_path.iterdir())) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert len(list(tmp_path.iterdir())) == 2, "the tasks never started"
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143 and "Traceback" not in stderr, (proc.returncode, stderr[-2000:])
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "stopped by SIGTERM before it finished" in errors[0], stderr[-2000:]


def test_the_workers_lines_reach_the_stage_whole_without_colour_codes_or_folding():
    """Ray folds lines that differ only in their numbers ("[repeated 3x across cluster]") and colours its
    prefixes; a stage's output to a file (dvc, CI) gets every worker's line as it was, and a progress bar."""
    code = ("from sim import fanout; from tests.fanout_tasks import print_progress\n"
            "print(fanout.run(print_progress, [1, 2, 3, 4], workers=2, label='runs'))\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**env, "PYTHONPATH": str(REPO)},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "repeated" not in proc.stderr and "\x1b[" not in proc.stderr, proc.stderr
    for seed in (1, 2, 3, 4):
        for it in range(3):
            assert f"[1000] it {it + 1}/3 seed {seed} wait 0.{seed}{it} min" in proc.stderr, proc.stderr
    assert "runs: 4/4 done after" in proc.stderr  # not a terminal: a line per finished task, not a bar


def test_ray_leaves_print_alone_so_a_stages_functions_still_pickle():
    """Ray's driver relays a worker's output through tqdm_ray, which by default replaces
    builtins.print; a function of the stage's ``__main__`` (pickled by value) whose default
    argument is the original print then fails to pickle for the next task ("not the same object as
    builtins.print": a flaky `dvc exp run` in CI). The test calls what Ray's log thread calls,
    so the race is taken out: the fan-out must keep print as it is."""
    code = ("import builtins\n"
            "from sim import fanout\n"
            "def task(item, shared, log=print):\n"
            "    log('worker', item, flush=True)\n"
            "    return item\n"
            "with fanout.session(workers=2):\n"
            "    original = builtins.print\n"
            "    from ray.experimental import tqdm_ray\n"
            "    tqdm_ray.instance()\n"
            "    assert builtins.print is original, 'Ray replaced builtins.print'\n"
            "    assert fanout.run(task, [1, 2], workers=2) == [1, 2]\n")
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "RAY_TQDM_PATCH_PRINT")}
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                          check=False, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]


def _parent(pid: int) -> int:
    """The parent of ``pid`` from /proc (0 when it has gone)."""
    try:
        stat = (Path("/proc") / str(pid) / "stat").read_text()
    except OSError:
        return 0
    return int(stat.rsplit(")", 1)[1].split()[1])  # the field after the state; the name may hold ")"


def _descends_from(pid: int, root: int) -> bool:
    while pid > 1:
        if pid == root:
            return True
        pid = _parent(pid)
    return False


def _ray_task_pids(root: int) -> list[int]:
    """Processes under ``root`` that are running a fan-out task now (Ray titles a busy worker
    ray::<function>). Only the stage's own: the local Ray it started runs below it, and another run
    on the same machine (a ``dvc repro`` beside the tests) must not lose its workers."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes()
            except OSError:
                continue
            if cmd.startswith(b"ray::fanout_task") and _descends_from(int(d.name), root):
                pids.append(int(d.name))
    return pids


def test_a_killed_worker_is_retried_and_training_ends_as_if_unbroken(tmp_path):
    scenario = random_scenario(11, n=4, rate=0.3, max_tt=300).with_fleet(60)
    model = write_model_dir(scenario, tmp_path / "model")
    changes = {"eval.fleets": [60], "sim.horizon_s": 1000, "sim.neighbors": 2, "sim.obs_due_intervals": 2,
               "sim.dispatch_ratio": 0.5, "ppo.profile": "smoke", "ppo.profiles.smoke.iterations": 60,
               "ppo.profiles.smoke.seeds": 2}

    def cmd(out: Path, workers: int) -> list[str]:
        p = P.write(tmp_path / f"params_{workers}.yaml", changes, ray__workers=workers)
        return [sys.executable, "-m", "sim.train", "--params", str(p), "--model-dir", str(model),
                "--out", str(out), "--live-dir", str(tmp_path / f"live_{out.name}")]

    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"PYTHONPATH": str(REPO)}
    killed = tmp_path / "killed"
    proc = subprocess.Popen(cmd(killed, 2), cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 180
    found = []  # a new run trains in the work area until it finishes (sim.train.work_dir)
    while not found and time.time() < deadline and proc.poll() is None:
        found = list((tmp_path / ".training" / "killed" / "fleet_60").glob("seed_1.run-*/checkpoint.pt"))
        time.sleep(0.05)
    assert found, "no checkpoint before the deadline"
    ckpt = found[0]
    victims = _ray_task_pids(proc.pid)
    assert victims, "no busy Ray worker found"
    for pid in victims:
        os.kill(pid, signal.SIGKILL)
    done_at_kill = json.loads(load_checkpoint(ckpt)["state"])["iteration"]
    assert done_at_kill < 60, "training finished before its worker could be killed"
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert "resuming from" in err  # the retried task went on from its checkpoint
    # The same jobs without Ray, in one process and unbroken: the same weights, bit for bit.
    clean = subprocess.run(cmd(tmp_path / "clean", 1), cwd=REPO, env=env, capture_output=True, text=True, check=False)
    assert clean.returncode == 0, clean.stderr[-2000:]
    for seed in (0, 1):
        a = load_checkpoint(killed / "fleet_60" / f"seed_{seed}" / "checkpoint.pt")["agent"]
        b = load_checkpoint(tmp_path / "clean" / "fleet_60" / f"seed_{seed}" / "checkpoint.pt")["agent"]
        assert all(torch.equal(a[k], b[k]) for k in a), seed
        pa = load_checkpoint(killed / "fleet_60" / f"seed_{seed}" / "policy.pt")["agent"]
        pb = load_checkpoint(tmp_path / "clean" / "fleet_60" / f"seed_{seed}" / "policy.pt")["agent"]
        assert all(torch.equal(pa[k], pb[k]) for k in pa), seed
    live = tmp_path / "live_killed" / "fleet_60" / "seed_1" / "plots" / "metrics" / "policy_loss.tsv"
    assert [int(line.split("\t")[0]) for line in live.read_text().strip().splitlines()[1:]] == list(range(60))


def test_the_evaluation_writes_the_same_bytes_however_its_tasks_are_spread(tmp_path):
    from sim import evaluate

    model = write_model_dir(random_scenario(5, n=5, rate=0.4, max_tt=300), tmp_path / "model")
    changes = {"sim.horizon_s": 2000, "sim.neighbors": 3, "sim.dispatch_ratio": 0.5, "eval.episodes": 3,
               "eval.fleets": [90, 60], "eval.policies": ["MaxWeight", "BackPressure", "Proportional", "None"]}
    outs = {}
    for workers in (1, 2):
        params = P.write(tmp_path / f"params_{workers}.yaml", changes, ray__workers=workers)
        outs[workers] = tmp_path / f"out_{workers}"
        evaluate.main(["--params", str(params), "--model-dir", str(model), "--out", str(outs[workers])])
    for name in ("metrics.json", "episodes.csv", "sample_paths.npz", "summary.json"):
        assert (outs[1] / name).read_bytes() == (outs[2] / name).read_bytes(), name
