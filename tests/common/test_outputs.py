"""common.outputs: a stage's outputs are replaced as one unit, and checked before anything changes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.errors import UserError, stage_lock
from common.outputs import atomic_outputs, journal_path, prepare_outputs, temp_sibling
from tests.helpers import REPO, make_immutable


def _write_set(targets, texts):
    with atomic_outputs(*targets) as tmps:
        for tmp, text in zip(tmps, texts):
            if text is None:
                tmp.mkdir()
                (tmp / "inner.txt").write_text("dir")
            else:
                tmp.write_text(text)


def test_a_failed_block_leaves_the_previous_set_and_no_temp(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "sub" / "b.csv"
    _write_set([a, b], ["old a", "old b"])
    with pytest.raises(RuntimeError), atomic_outputs(a, b) as (ta, tb):
        ta.write_text("new a")
        raise RuntimeError("the stage failed")
    assert a.read_text() == "old a" and b.read_text() == "old b"
    assert sorted(p.name for p in tmp_path.rglob(".*")) == []


def test_a_directory_output_is_replaced_whole(tmp_path):
    d = tmp_path / "tables"
    _write_set([d], [None])
    (d / "stale.csv").write_text("from an older run")
    _write_set([d], [None])
    assert sorted(p.name for p in d.iterdir()) == ["inner.txt"]


def test_temporaries_in_a_scratch_folder_leave_the_output_folders_alone_until_the_set_is_replaced(tmp_path):
    """Training's temporaries live for minutes: in a scratch folder outside the outputs, a kill leaves the
    output folders exactly as they were, and a dead writer's temporaries there are removed by the next run."""
    out, log, scratch = tmp_path / "models" / "seed_0", tmp_path / "logs" / "seed_0", tmp_path / "work"
    _write_set([log, out], [None, None])
    before = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    with atomic_outputs(log, out, scratch=scratch) as temps:
        assert all(t.parent == scratch for t in temps) and len(set(temps)) == 2  # two targets named seed_0
        for t in temps:
            t.mkdir()
            (t / "inner.txt").write_text("new")
        assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if scratch not in p.parents
                      and p != scratch) == before
    assert (out / "inner.txt").read_text() == (log / "inner.txt").read_text() == "new"
    assert list(scratch.iterdir()) == []
    dead = scratch / ".seed_0.0.tmp999999999"  # a killed writer's (no such process)
    dead.mkdir()
    with atomic_outputs(log, out, scratch=scratch) as temps:
        assert not dead.exists()
        for t in temps:
            t.write_text("file")
    assert out.read_text() == "file"


def _killed_halfway(targets, texts, renamed: int):
    """The files a run killed after ``renamed`` of its renames leaves: temps, a journal, some targets."""
    pid = 999_999_999  # no such process
    temps = [t.with_name(f".{t.stem}.tmp{pid}{t.suffix}") for t in targets]
    for tmp, text in zip(temps, texts):
        tmp.write_text(text)
    journal_path(targets).write_text(json.dumps({"pairs": [[str(a), str(b)] for a, b in zip(temps, targets)]}))
    for tmp, target in list(zip(temps, targets))[:renamed]:
        os.replace(tmp, target)


def test_the_next_run_completes_a_replacement_that_was_killed_between_renames(tmp_path):
    targets = [tmp_path / "x.parquet", tmp_path / "funnel.json", tmp_path / "daily.csv"]
    _write_set(targets, ["old x", "old f", "old d"])
    _killed_halfway(targets, ["new x", "new f", "new d"], renamed=1)
    assert [t.read_text() for t in targets] == ["new x", "old f", "old d"]  # the mix a kill leaves
    prepare_outputs(*targets)
    assert [t.read_text() for t in targets] == ["new x", "new f", "new d"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["daily.csv", "funnel.json", "x.parquet"]


def test_a_rename_that_fails_midway_puts_the_whole_old_set_back_and_names_the_output(tmp_path, monkeypatch):
    """A replacement that fails after some renames (an output another process holds, a file system
    error) used to leave the new files beside the old ones; now the old set comes back, all of it."""
    targets = [tmp_path / "metrics.json", tmp_path / "summary.json", tmp_path / "sample_paths.npz",
               tmp_path / "tables"]
    _write_set(targets, ["old m", "old s", "old p", None])
    targets.insert(0, tmp_path / "episodes.csv")  # an output the old set did not have: it must not appear
    real, victim = os.replace, tmp_path / "sample_paths.npz"

    def refuse_the_third(src, dst):
        if Path(dst) == victim and ".tmp" in Path(src).name:
            raise PermissionError(1, "Operation not permitted", str(dst))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", refuse_the_third)
    with pytest.raises(UserError, match=r"sample_paths\.npz: could not be replaced .*previous outputs are kept"):
        _write_set(targets, ["new e", "new m", "new s", "new p", None])
    monkeypatch.setattr(os, "replace", real)
    assert [t.read_text() for t in targets[1:4]] == ["old m", "old s", "old p"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "sample_paths.npz", "summary.json",
                                                           "tables"]  # no temporary, no journal left


def test_an_interrupt_between_two_renames_leaves_the_journal_and_the_next_run_completes_the_set(tmp_path,
                                                                                                   monkeypatch):
    targets = [tmp_path / "a.json", tmp_path / "b.csv", tmp_path / "c.npz"]
    _write_set(targets, ["old a", "old b", "old c"])
    real = os.replace

    def interrupt_at_b(src, dst):
        if Path(dst) == targets[1] and ".tmp" in Path(src).name:
            raise KeyboardInterrupt  # Ctrl-C under dvc, between the first rename and the second
        return real(src, dst)

    monkeypatch.setattr(os, "replace", interrupt_at_b)
    with pytest.raises(KeyboardInterrupt):
        _write_set(targets, ["new a", "new b", "new c"])
    monkeypatch.setattr(os, "replace", real)
    assert journal_path(targets).exists()  # the mix on disk is recorded, not forgotten
    prepare_outputs(*targets)
    assert [t.read_text() for t in targets] == ["new a", "new b", "new c"]


def test_an_immutable_output_is_refused_before_the_work_and_before_any_rename(tmp_path):
    targets = [tmp_path / "a.json", tmp_path / "b.npz", tmp_path / "c.csv"]
    _write_set(targets, ["old a", "old b", "old c"])
    if os.geteuid() != 0 or not make_immutable(targets[1], True):  # the attribute, not mode bits
        pytest.skip("cannot set the immutable attribute here (chattr, root, a file system that keeps it)")
    try:
        with pytest.raises(UserError, match=r"b\.npz: this output cannot be replaced .*immutable"):
            prepare_outputs(*targets)  # a stage's first step: before any work
        with pytest.raises(UserError, match=r"b\.npz: this output cannot be replaced"):
            _write_set(targets, ["new a", "new b", "new c"])
    finally:
        make_immutable(targets[1], False)
    assert [t.read_text() for t in targets] == ["old a", "old b", "old c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.npz", "c.csv"]


def test_a_full_disk_while_writing_names_the_outputs_and_keeps_the_old_ones(tmp_path):
    import errno

    targets = [tmp_path / "a.json", tmp_path / "b.csv"]
    _write_set(targets, ["old a", "old b"])
    with pytest.raises(UserError, match=r"a\.json: no space left on the device while writing it \(one of "
                                        r".*a\.json, .*b\.csv\)"):
        with atomic_outputs(*targets) as (ta, tb):
            ta.write_text("new a")
            raise OSError(errno.ENOSPC, "No space left on device")  # what write() raises: no file name
    assert [t.read_text() for t in targets] == ["old a", "old b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.csv"]


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of 32 pages at tmp_path/disk, where the machine lets this user mount one."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=128k", "tmpfs", str(disk)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    yield disk
    subprocess.run(["umount", str(disk)], capture_output=True)


def test_a_disk_that_fills_while_writing_names_the_file_being_written_and_keeps_the_old_set(small_disk):
    """A real full disk: the second output's write fails. The message used to name every output alike."""
    targets = [small_disk / "a.json", small_disk / "b.csv", small_disk / "c.txt"]
    _write_set(targets, ["old a", "old b", "old c"])
    with pytest.raises(UserError, match=r"/disk/b\.csv: no space left on the device while writing it") as ei:
        with atomic_outputs(*targets) as (ta, tb, tc):
            ta.write_text("new a")
            tb.write_bytes(b"x" * 256 * 1024)  # twice the disk
            tc.write_text("new c")
    assert "\n" not in str(ei.value)
    assert [t.read_text() for t in targets] == ["old a", "old b", "old c"]
    assert sorted(p.name for p in small_disk.iterdir()) == ["a.json", "b.csv", "c.txt"]


def test_a_disk_with_no_room_left_for_the_journal_names_it_and_keeps_the_old_set(small_disk):
    """The outputs fit to the last byte and the journal does not: that write failed outside the stage's block,
    with Errno 28, no file name, a traceback and the temporaries left behind."""
    targets = [small_disk / "a.json", small_disk / "b.csv"]
    _write_set(targets, ["old a", "old b"])
    with pytest.raises(UserError, match=r"/disk/\.a\.journal: no space left on the device while writing it"):
        with atomic_outputs(*targets) as (ta, tb):
            ta.write_text("new a")
            free = os.statvfs(small_disk)
            tb.write_bytes(b"x" * (free.f_bavail * free.f_frsize))  # every byte that is left
    assert [t.read_text() for t in targets] == ["old a", "old b"]
    assert sorted(p.name for p in small_disk.iterdir()) == ["a.json", "b.csv"]


def test_a_reader_refuses_a_set_whose_replacement_was_interrupted(tmp_path):
    from common.contracts import evaluation

    out = tmp_path / "results" / "evaluate"
    out.mkdir(parents=True)
    journal_path(evaluation.paths(out)).write_text(json.dumps({"pairs": []}))
    with pytest.raises(UserError, match=r"\.metrics\.journal: the outputs beside it are half replaced"):
        evaluation.read(out)


def test_temp_files_of_dead_writers_are_removed_and_live_ones_kept(tmp_path):
    target = tmp_path / "out.csv"
    dead = tmp_path / ".out.tmp999999999.csv"
    dead.write_text("killed run")
    live = temp_sibling(target)  # this process's own: alive
    live.write_text("being written")
    foreign = tmp_path / ".notes.txt"
    foreign.write_text("not ours")
    prepare_outputs(target)
    assert not dead.exists() and live.exists() and foreign.exists()


def test_an_unwritable_output_location_is_one_line_naming_it(tmp_path):
    blocker = tmp_path / "results"
    blocker.write_text("a file where the output folder should be")
    with pytest.raises(UserError, match="results.*is a file"):
        prepare_outputs(blocker / "evaluate" / "metrics.json")


def test_an_unreadable_journal_is_named(tmp_path):
    target = tmp_path / "a.csv"
    journal_path([target]).write_text("{not json")
    with pytest.raises(UserError, match=r"\.a\.journal"):
        prepare_outputs(target)


def test_the_stage_lock_refuses_a_second_holder(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import time\nfrom common.errors import stage_lock\n"
         "with stage_lock('demo'):\n    print('held', flush=True)\n    time.sleep(30)"],
        cwd=tmp_path, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})
    lock = tmp_path / ".stage.lock"
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(UserError, match=r"stage demo \(pid \d+, since 20\d\d-\d\d-\d\d \d\d:\d\d:\d\d.*\) holds this "
                                            r"workspace's stage lock"), stage_lock("other", lock):
            pass
        # asking a stage for its --help, or checking the params, waits for no lock
        for cmd in (["-m", "sim.train", "--help"], ["-m", "config", str(REPO / "params.yaml")]):
            r = subprocess.run([sys.executable, *cmd], cwd=tmp_path, capture_output=True, text=True,
                               env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
            assert r.returncode == 0 and "stage lock" not in r.stderr, (cmd, r.stderr)
    finally:
        holder.kill()
        holder.wait()
    with stage_lock("after", lock):  # the kernel released the killed holder's lock
        pass


def test_a_stage_lock_that_cannot_be_opened_is_an_error_not_a_lock_turned_off(tmp_path):
    lock = tmp_path / ".stage.lock"
    lock.mkdir()  # e.g. a folder left where the lock file should be
    with pytest.raises(UserError, match=r"\.stage\.lock: cannot open the stage lock"), stage_lock("demo", lock):
        pass


def test_a_dead_writers_folder_that_another_task_is_clearing_too_is_no_error(tmp_path, monkeypatch):
    """Two Ray tasks retried after their workers were killed clear the same dead writer's temporary
    dvclive folder at once: entries the other one deletes mid-walk are not an error (the slower one
    failed the train stage with ``plots: No such file or directory`` before)."""
    import contextlib
    import shutil

    target = tmp_path / "seed_0"
    dead = tmp_path / ".seed_0.tmp999999999"
    (dead / "plots" / "metrics").mkdir(parents=True)
    (dead / "plots" / "metrics" / "avg_wait_min.tsv").write_text("step\tavg_wait_min\n")
    (dead / "metrics.json").write_text("{}")
    real_scandir = os.scandir
    raced = []

    def scandir_then_the_other_task_deletes(path=None):
        with real_scandir(path) as it:
            entries = list(it)
        if not raced and any(e.name == "plots" for e in entries):
            shutil.rmtree(dead / "plots")  # the other task, between our listing and our deleting
            raced.append(True)
        return contextlib.nullcontext(iter(entries))

    monkeypatch.setattr(os, "scandir", scandir_then_the_other_task_deletes)
    prepare_outputs(target)
    monkeypatch.undo()
    assert raced and not dead.exists()


def test_rmtree_errors_other_than_a_missing_entry_still_raise():
    from common.outputs import _missing_ok

    missing = FileNotFoundError(2, "No such file or directory", "plots")
    assert _missing_ok(os.lstat, "plots", (FileNotFoundError, missing, None)) is None
    denied = PermissionError(13, "Permission denied", "plots")
    with pytest.raises(PermissionError):
        _missing_ok(os.rmdir, "plots", (PermissionError, denied, None))
