"""The training runs' wall-clock record (common/contracts/training.py) and the train stage's pruning of
runs that are none of its jobs (sim/train.py), on files written by hand."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from common.contracts import training
from common.errors import UserError


def test_a_resumed_clock_keeps_the_iterations_up_to_its_checkpoint_and_adds_on(tmp_path):
    path = tmp_path / "seed_0.clock-abc.tsv"
    clock = training.Clock(path, 0)
    for it, wall in ((1, 2.0), (2, 3.0), (3, 4.0)):
        assert clock.add(it, wall, 720) == pytest.approx(720 / wall)
    assert clock.elapsed(3) == 9.0 and clock.elapsed(2) == 5.0
    # Killed after iteration 3, resumed from the checkpoint of iteration 2: iteration 3 is redone.
    again = training.Clock(path, 2)
    assert again.elapsed(2) == 5.0 and again.elapsed(3) is None
    again.add(3, 1.5, 720)
    assert training.read_clock(path) == {1: (2.0, 360.0), 2: (3.0, 240.0), 3: (1.5, 480.0)}
    assert training.elapsed(training.read_clock(path), 3) == 6.5
    assert training.elapsed({1: (2.0, None), 3: (1.0, None)}, 3) is None  # iteration 2 unknown


def test_a_malformed_clock_is_one_line_for_a_reader_and_a_fresh_start_for_a_run(tmp_path):
    path = tmp_path / "c.tsv"
    path.write_text("iteration\twall_s\tdecisions_per_s\n1\tsoon\t\n")
    with pytest.raises(UserError, match=r"c.tsv: line 2: expected an iteration"):
        training.read_clock(path)
    path.write_text("step\tvalue\n0\t1\n")
    with pytest.raises(UserError, match="expected the columns iteration, wall_s, decisions_per_s"):
        training.read_clock(path)
    said = []
    clock = training.Clock(path, 5, log=said.append)
    assert clock.rows == {} and "starting the clock afresh" in said[0]
    assert training.read_clock(path) == {}


def test_the_clock_is_named_by_the_work_stem_and_the_settings():
    stem = Path("models/.training/ppo/fleet_600/seed_1")
    assert training.clock_file(stem, "d1g") == Path("models/.training/ppo/fleet_600/seed_1.clock-d1g.tsv")


def test_the_train_stage_removes_the_runs_that_are_none_of_its_jobs(tmp_path):
    from sim.train import prune

    models, live = tmp_path / "models/ppo", tmp_path / "dvclive/train"
    for root in (models, live):
        for fleet, seed in ((1000, 0), (1000, 1), (1000, 2), (800, 0)):
            run = training.run_dir(root, fleet, seed)
            run.mkdir(parents=True)
            (run / "x").write_text("x")
    jobs = [SimpleNamespace(out=str(training.run_dir(models, 1000, s)), live=str(training.run_dir(live, 1000, s)))
            for s in (0, 1)]
    gone = prune(jobs, [models, live])
    assert sorted(p.relative_to(tmp_path).as_posix() for p in gone) == [
        "dvclive/train/fleet_1000/seed_2", "dvclive/train/fleet_800/seed_0",
        "models/ppo/fleet_1000/seed_2", "models/ppo/fleet_800/seed_0"]
    for root in (models, live):
        assert sorted(p.name for p in root.iterdir()) == ["fleet_1000"]
        assert sorted(p.name for p in (root / "fleet_1000").iterdir()) == ["seed_0", "seed_1"]
    assert prune(jobs, [models, live]) == []


def _run_with_a_clock(tmp_path: Path, clock_text: str):
    """One finished-looking run (settings, a validation curve) whose clock record holds ``clock_text``."""
    from sim.ppo.checkpoint import settings_digest

    out, live, work = tmp_path / "models/ppo/fleet_9/seed_0", tmp_path / "dvclive/train/fleet_9/seed_0", \
        tmp_path / "models/.training/ppo/fleet_9/seed_0"
    out.mkdir(parents=True)
    settings = {k: k for k in training.SETTINGS_KEYS}
    training.write_config(out / training.CONFIG, settings)
    (live / "plots/metrics").mkdir(parents=True)
    (live / "plots/metrics/val_avg_wait_min.tsv").write_text("step\tval_avg_wait_min\n0\t2.5\n1\t1.5\n")
    work.parent.mkdir(parents=True)
    training.clock_file(work, settings_digest(settings)).write_text(clock_text)
    return SimpleNamespace(out=str(out), live=str(live), work=str(work), fleet=9, seed=0)


def test_the_wall_time_table_reads_each_runs_clock(tmp_path):
    from sim.train import write_clock_table

    job = _run_with_a_clock(tmp_path, "iteration\twall_s\tdecisions_per_s\n1\t2.0\t10\n2\t3.0\t10\n")
    table = tmp_path / "logs/validation_by_wall_time.tsv"
    write_clock_table([job], table)
    # Iteration 1's validation came after 2 s of training, iteration 2's after 2 + 3 s.
    assert table.read_text().splitlines()[1:] == ["9\tseed 0\t1\t2\t2.5\t", "9\tseed 0\t2\t5\t1.5\t"]


def test_a_malformed_clock_leaves_its_run_out_of_the_wall_time_table_and_says_so(tmp_path, capsys):
    """The table is a log written after the stage's outputs: a clock it cannot read costs that run's
    wall times, in one line, never the stage."""
    from sim.train import write_clock_table

    job = _run_with_a_clock(tmp_path, "iteration\twall_s\tdecisions_per_s\n1\tsoon\t\n")
    table = tmp_path / "logs/validation_by_wall_time.tsv"
    write_clock_table([job], table)
    said = capsys.readouterr().err.strip().splitlines()
    assert len(said) == 1 and "expected an iteration" in said[0] and f"no wall times in {table}" in said[0]
    assert table.is_file() and "seed 0" not in table.read_text()


def test_a_landed_run_forgets_the_work_areas_partial_runs_and_other_clocks(tmp_path):
    from sim.train import forget_abandoned

    stem = tmp_path / "models/.training/ppo/fleet_9/seed_0"
    stem.parent.mkdir(parents=True)
    for name in ("seed_0.run-old", "seed_0.run-new", "seed_1.run-old"):
        (stem.parent / name).mkdir()
    for name in ("seed_0.clock-old.tsv", "seed_0.clock-new.tsv", "seed_1.clock-old.tsv"):
        (stem.parent / name).write_text("")
    forget_abandoned(SimpleNamespace(work=str(stem)), keep={stem.parent / "seed_0.clock-new.tsv"})
    assert sorted(p.name for p in stem.parent.iterdir()) == [
        "seed_0.clock-new.tsv", "seed_1.clock-old.tsv", "seed_1.run-old"]
