"""Fault injection: bad parameters, kills and unwritable folders never lose an output.

One workspace runs the whole pipeline on small settings (as tests/test_pipeline_e2e.py).
Then each case breaks something, runs the stage or ``dvc repro``, and checks:

* a non-zero exit and no traceback;
* one ``error:`` line that names the parameter or file at fault;
* every output from before (data/, results/, reports/, models/, dvclive/, dvc.lock)
  byte-identical afterwards, and ``dvc status`` clean once the fault is undone.

The kill cases SIGKILL a stage at each of its output replacements (through
tests/faults/sitecustomize.py) and check that the next run completes the
interrupted set: the outputs are then all new, byte for byte those of an
uninterrupted run, and no temporary file is left.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from common.io import sha256_file
from tests.helpers import make_immutable
from tests.workspace import dvc, env, make_workspace, run, set_dotted

pytestmark = pytest.mark.slow

SMALL = {
    "data.sample_rows": 400_000,
    "ppo.profile": "smoke",
    "ppo.sweep.alphas": [1.0, 100.0],
    "ppo.sweep.iterations": 2,
    "ppo.seeds": 1,
    "ray.workers": 1,  # no Ray: the faults are the stages', and Ray's start-up would double this suite's time
    "eval.episodes": 2,
}
OUTPUT_ROOTS = ("data", "results", "reports", "models", "dvclive")
FAULTS = Path(__file__).parents[1] / "faults"


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    root = make_workspace(tmp_path_factory.mktemp("faults"), SMALL)
    dvc("repro", cwd=root)
    shutil.copy(root / "params.yaml", root / "params.yaml.orig")
    return root


def _is_temp(p: Path) -> bool:
    return p.name.startswith(".") and (".tmp" in p.name or ".old" in p.name or p.name.endswith(".journal"))


def snapshot(root: Path) -> dict[str, str]:
    """sha256 of every output file and of dvc.lock (temporary files aside: see temp_leftovers)."""
    files = {"dvc.lock": sha256_file(root / "dvc.lock")}
    for top in OUTPUT_ROOTS:
        for p in sorted((root / top).rglob("*")):
            if p.is_file() and p.name != ".gitignore" and not any(_is_temp(q) for q in (p, *p.parents)):
                files[str(p.relative_to(root))] = sha256_file(p)
    return files


def temp_leftovers(root: Path) -> list[str]:
    return [str(p.relative_to(root)) for top in OUTPUT_ROOTS for p in (root / top).rglob(".*") if _is_temp(p)]


def assert_clean_failure(r: subprocess.CompletedProcess, *names: str) -> None:
    text = r.stdout + r.stderr
    assert r.returncode != 0, text
    assert "Traceback" not in text, text
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, text
    for name in names:
        assert name in errors[0], errors[0]


def setting(dotted: str, value):
    """An edit of params.yaml that sets one key (through YAML: the workspace's file is a YAML dump)."""
    def edit(text: str) -> str:
        params = yaml.safe_load(text)
        set_dotted(params, dotted, value)
        return yaml.safe_dump(params, sort_keys=False)
    return edit


def text_edit(pattern: str, replacement: str):
    """An edit of params.yaml's text, for what YAML cannot express once parsed (duplicates, bare dates)."""
    def edit(text: str) -> str:
        new, n = re.subn(pattern, replacement, text, count=1, flags=re.MULTILINE)
        assert n == 1, pattern
        return new
    return edit


class edited_params:
    """Edit params.yaml for the block, and put the file back afterwards."""

    def __init__(self, root: Path, edit):
        self.path, self.edit = root / "params.yaml", edit

    def __enter__(self):
        self.text = self.path.read_text()
        self.path.write_text(self.edit(self.text))

    def __exit__(self, *exc):
        self.path.write_text(self.text)


# Each: (what the issue calls it, the edit, what the error message must name). DVC reads params.yaml
# itself before any stage runs, and stops on two of these with its own one-line ERROR (DVC_FIRST):
# those cases also run the stage directly, which must give our own one line.
BAD_PARAMS = [
    ("unknown key in fit", setting("fit.bogus", 1), "fit.bogus"),
    ("unquoted invalid date", text_edit(r"^(\s*holiday_cutoff:).*$", r"\1 2019-02-30"), "clean.holiday_cutoff"),
    ("duplicate key", text_edit(r"^alpha: 10.0$", "alpha: 10.0\nalpha: 5.0"), "alpha"),
    ("neighbours beyond the zones", setting("sim.neighbors", 25), "sim.neighbors"),
    ("bin of seconds, under a minute", setting("demand.bins", [["08:00:00", "08:00:30"]]), "demand.bins"),
    ("wrong type", setting("model.speed_mph", "fast"), "model.speed_mph"),
    ("unknown reading", setting("reward.evmt_unit", "furlongs"), "reward.evmt_unit"),
    ("unknown policy", setting("eval.policies", ["PPOO", "MaxWeight"]), "PPOO"),
    ("dispatch ratio missing a fleet", setting("sim.dispatch_ratio", {1000: 0.5}), "sim.dispatch_ratio"),
]

DVC_FIRST = {"unquoted invalid date": "day is out of range for month", "duplicate key": 'duplicate key "alpha"'}


@pytest.mark.parametrize("case,edit,name", BAD_PARAMS, ids=[c[0] for c in BAD_PARAMS])
def test_bad_parameter_under_dvc_repro_keeps_every_output(ws, case, edit, name):
    before = snapshot(ws)
    with edited_params(ws, edit):
        r = dvc("repro", cwd=ws, check=False)
    text = r.stdout + r.stderr
    assert r.returncode != 0, text
    assert "Traceback" not in text
    ours = [line for line in text.splitlines() if line.startswith("error:")]
    if case in DVC_FIRST:
        assert not ours and DVC_FIRST[case] in text, text
        with edited_params(ws, edit):
            r = run(["python", "-m", "pipeline.clean"], cwd=ws, check=False)
        assert_clean_failure(r, name)
    else:
        assert len(ours) == 1 and name in ours[0], text
    assert snapshot(ws) == before
    assert temp_leftovers(ws) == []
    assert "up to date" in dvc("status", cwd=ws).stdout


def _stage_env(**extra: str) -> dict:
    return {"PYTHONPATH": str(FAULTS), **extra}


def _replacements(ws: Path, module: str, tmp_path: Path) -> list[str]:
    """Run ``module`` once, counting its os.replace calls (the run itself changes nothing we keep)."""
    log = tmp_path / f"{module}.replaces"
    run(["python", "-m", module], cwd=ws, extra_env=_stage_env(RIDEHAIL_COUNT_REPLACE=str(log)))
    return log.read_text().splitlines()


@pytest.mark.parametrize("module,key,value", [
    ("pipeline.clean", "clean.passengers", [1, 5]),
    ("pipeline.fit", "fit.jitter_ties", False),
    ("pipeline.demand", "model.speed_mph", 12.0),
])
def test_sigkill_at_each_output_replacement_leaves_old_or_completes_new(ws, tmp_path, module, key, value):
    before = snapshot(ws)
    with edited_params(ws, setting(key, value)):
        n = len(_replacements(ws, module, tmp_path))
        new_outputs = snapshot(ws)
        assert new_outputs != before
        # Back to the old outputs, then kill a run at each replacement in turn (a spread of them for
        # demand's 15: the journal, the first, the middle and the last).
        for k in (range(1, n + 1) if n <= 6 else sorted({1, 2, n // 2, n})):
            with edited_params(ws, lambda _: (ws / "params.yaml.orig").read_text()):
                run(["python", "-m", module], cwd=ws)
            assert snapshot(ws) == before
            r = run(["python", "-m", module], cwd=ws, check=False,
                    extra_env=_stage_env(RIDEHAIL_KILL_AT_REPLACE=str(k)))
            assert r.returncode == -signal.SIGKILL, (k, r.stderr)
            if k == 1:  # killed before its journal: nothing was replaced
                assert snapshot(ws) == before, k
            run(["python", "-m", module], cwd=ws)
            assert snapshot(ws) == new_outputs, k
            assert temp_leftovers(ws) == [], k
    for stage in ("clean", "fit", "demand"):
        dvc("repro", stage, cwd=ws)
    assert snapshot(ws) == before


def _start(cmd: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, cwd=cwd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def _wait_for_stage(proc: subprocess.Popen, stage: str, timeout: float = 300) -> None:
    t0 = time.monotonic()
    for line in proc.stdout:
        if f"Running stage '{stage}'" in line:
            return
        assert time.monotonic() - t0 < timeout
    raise AssertionError(f"stage {stage} never started")


def test_sigkill_in_the_middle_of_a_stage_under_dvc_repro(ws):
    before = snapshot(ws)
    with edited_params(ws, setting("eval.episodes", 3)):
        proc = _start(["dvc", "repro", "evaluate"], ws)
        _wait_for_stage(proc, "evaluate")
        time.sleep(4)  # into the episodes
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    time.sleep(0.5)
    assert snapshot(ws) == before
    assert "up to date" in dvc("status", cwd=ws).stdout


def test_a_rerun_is_refused_while_the_stage_of_a_killed_dvc_still_runs(ws):
    before = snapshot(ws)
    with edited_params(ws, setting("eval.episodes", 3)):
        proc = _start(["dvc", "repro", "evaluate"], ws)
        _wait_for_stage(proc, "evaluate")
        time.sleep(2)
        os.kill(proc.pid, signal.SIGKILL)  # dvc only: its stage runs on, orphaned
        proc.wait()
        holder = (ws / ".stage.lock").read_text()
        assert "sim.evaluate" in holder
        r = run(["python", "-m", "sim.evaluate"], cwd=ws, check=False)
        assert_clean_failure(r, ".stage.lock", "sim.evaluate")
        os.killpg(proc.pid, signal.SIGKILL)  # the orphan is still in dvc's session
    time.sleep(0.5)
    assert snapshot(ws) == before


def _evaluate_with_locked(ws: Path, locked: Path) -> tuple[subprocess.CompletedProcess, dict]:
    """Run a short evaluation with ``locked`` made immutable (it must be, or the caller skips first); the
    result and the outputs' snapshot from before. The refusal must come before the episodes."""
    try:
        before = snapshot(ws)
        t0 = time.monotonic()
        r = run(["python", "-m", "sim.evaluate", "--episodes", "3"], cwd=ws, check=False)
        elapsed = time.monotonic() - t0
    finally:
        make_immutable(locked, False)
    assert elapsed < 30, f"failed after {elapsed:.0f} s: the check must come before the episodes"
    return r, before


def test_read_only_output_folder_fails_before_the_work_and_keeps_outputs(ws):
    folder = ws / "results/evaluate"
    if not make_immutable(folder, True):
        pytest.skip("cannot make a folder read-only here (chattr unavailable)")
    r, before = _evaluate_with_locked(ws, folder)
    assert_clean_failure(r, "results/evaluate", "not writable")
    assert snapshot(ws) == before


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: max(1, path.stat().st_size // 3)])


def _drop_columns(path: Path) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(",".join(c for c in line.split(",")[:2]) for line in lines) + "\n")


def _drop_key(key: str):
    def edit(path: Path) -> None:
        obj = json.loads(path.read_text())
        del obj[key]
        path.write_text(json.dumps(obj))
    return edit


@pytest.mark.parametrize("module,victim,damage,expect", [
    ("pipeline.fit", "data/clean/trips.parquet", _truncate, "not a readable table"),
    ("pipeline.fit", "data/zones/zones.csv", _drop_columns, "missing column(s) in_network"),
    ("pipeline.demand", "results/fit/selected_zones.json", _drop_key("zones"), "missing key(s) zones"),
    ("sim.evaluate", "models/ppo/fleet_1000/seed_0/policy.pt", _truncate, "not a readable policy or checkpoint file"),
], ids=["truncated parquet", "zones without columns", "selection without zones", "truncated policy"])
def test_a_corrupted_intermediate_is_one_line_naming_it_and_changes_nothing(ws, module, victim, damage, expect):
    """The files between stages used to give polars', Python's or torch's traceback when damaged."""
    path = ws / victim
    saved = path.read_bytes()
    damage(path)
    try:
        before = snapshot(ws)
        r = run(["python", "-m", module], cwd=ws, check=False)
        assert_clean_failure(r, victim, expect)
        assert snapshot(ws) == before
    finally:
        path.write_bytes(saved)


def test_an_output_that_cannot_be_replaced_is_refused_before_the_work_and_the_set_stays_whole(ws):
    """`chattr +i results/evaluate/sample_paths.npz` used to let the evaluation rename three of its five
    outputs, exit naming a temporary file, and fail the same way on every rerun; the report then read the mix."""
    victim = ws / "results/evaluate/sample_paths.npz"
    if os.geteuid() != 0 or not make_immutable(victim, True):
        pytest.skip("cannot make a file immutable here (needs root and chattr)")
    r, before = _evaluate_with_locked(ws, victim)
    assert_clean_failure(r, "results/evaluate/sample_paths.npz", "cannot be replaced")
    assert snapshot(ws) == before and temp_leftovers(ws) == []
    r = run(["python", "-m", "reports.report_results"], cwd=ws, check=False)
    assert r.returncode == 0, r.stderr  # the set is whole: the report reads it


def test_a_full_disk_is_one_line_naming_the_outputs_and_keeps_the_old_ones(ws, tmp_path):
    """A small tmpfs mounted over results/evaluate, with room for the old outputs and little more: the
    evaluation's write fails with ENOSPC, which used to print Errno 28 with no file name."""
    folder = ws / "results/evaluate"
    saved = tmp_path / "saved"
    shutil.copytree(folder, saved)
    size = sum(p.stat().st_size for p in saved.rglob("*") if p.is_file())
    pages = (size // 4096) + len(list(saved.rglob("*"))) + 8  # the old set, one page per file, and a little
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={pages * 4096}", "tmpfs",
                                            str(folder)], capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        for p in saved.iterdir():
            (shutil.copytree if p.is_dir() else shutil.copy2)(p, folder / p.name)
        before = snapshot(ws)
        r = run(["python", "-m", "sim.evaluate", "--episodes", "3"], cwd=ws, check=False)
        assert_clean_failure(r, "results/evaluate", "no space left on the device")
        assert snapshot(ws) == before and temp_leftovers(ws) == []
    finally:
        subprocess.run(["umount", str(folder)], capture_output=True)
