"""The memory check of the stages: the estimate of a batch's memory, and the refusal against MemAvailable."""

from __future__ import annotations

import numpy as np
import pytest

from common import machine
from common.errors import UserError
from sim.state import allocate, state_bytes
from tests.scenarios import paper_like_scenario


@pytest.mark.parametrize("batch,n,ring,decisions,capacity", [(1, 2, 2, 1, 0), (3, 20, 1024, 360, 47_000),
                                                              (2, 70, 4096, 5, 10)])
def test_the_estimate_of_a_batch_is_what_allocating_it_takes(batch, n, ring, decisions, capacity):
    """A consistency check of state_bytes against allocate: it fails when one changes without the other."""
    st = allocate(batch, n, ring, decisions, capacity)
    assert state_bytes(batch, n, ring, decisions, capacity) == sum(np.asarray(a).nbytes for a in st)


def test_mem_available_is_read_in_bytes_and_a_missing_or_odd_file_says_nothing(tmp_path):
    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       24000000 kB\nMemFree:  100 kB\nMemAvailable:   2048 kB\n")
    assert machine.available_bytes(info) == 2048 * 1024
    assert machine.available_bytes(tmp_path / "absent") is None
    (tmp_path / "odd").write_text("MemAvailable: lots\n")
    assert machine.available_bytes(tmp_path / "odd") is None
    machine.check_memory(2048 * 1024, "x", "y", info)  # exactly what there is: accepted
    with pytest.raises(UserError, match=r"^episodes would need about 0\.0 GiB .* MemAvailable\); lower them$"):
        machine.check_memory(2048 * 1024 + 1, "episodes", "lower them", info)
    machine.check_memory(10**18, "x", "y", tmp_path / "absent")  # unknown: no refusal


def test_the_stages_refuse_batches_the_machine_cannot_hold_before_any_work(tmp_path, monkeypatch):
    from sim.evaluate import check_batch_memory
    from sim.ppo.jobs import train_jobs
    from sim.schema import TrainView
    from sim.train import check_batch_memory as check_training
    from tests import params as P
    from sim.scenario import write_model_dir

    info = tmp_path / "meminfo"
    info.write_text("MemAvailable:   4194304 kB\n")  # 4 GiB
    monkeypatch.setattr(machine, "MEMINFO", info)
    sc = paper_like_scenario()
    check_batch_memory(sc, P.sim(), 10, 2)  # the default evaluation: well under 1 GiB
    with pytest.raises(UserError, match=r"eval\.episodes = 10000 .* 2 policy runs at once .* lower eval\.episodes"):
        check_batch_memory(sc, P.sim(), 10_000, 2)
    model = write_model_dir(sc, tmp_path / "model")
    jobs = train_jobs(P.view(TrainView), model_dir=model)
    check_training(jobs, [sc] * len(jobs), 2)  # the default run's training
    big = train_jobs(P.view(TrainView, {"ppo.episodes_per_iteration": 2000}), model_dir=model)
    with pytest.raises(UserError, match=r"ppo\.episodes_per_iteration = 2000 .* 2 training runs at once"):
        check_training(big, [sc] * len(big), 2)


def test_the_training_checks_load_each_jobs_scenario_once(tmp_path, monkeypatch):
    """The memory check reused the largest job's scenario by loading its model again (seconds on a large one)."""
    from sim import fanout, train
    from sim.ppo.jobs import train_jobs
    from sim.scenario import write_model_dir
    from sim.schema import TrainView
    from tests import params as P

    model = write_model_dir(paper_like_scenario(), tmp_path / "model")
    jobs = train_jobs(P.view(TrainView), model, tmp_path / "ppo", tmp_path / "live", device="cpu")
    real, loaded = train._setup, []
    monkeypatch.setattr(train, "_setup", lambda job: loaded.append(job) or real(job))
    monkeypatch.setattr(fanout, "run", lambda *args, **kwargs: [])  # the checks only, no training
    train.run_jobs(jobs, P.view(TrainView).ray)
    assert len(jobs) > 1 and loaded == jobs
