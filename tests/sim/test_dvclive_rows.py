"""sim.ppo.algorithm._log_row writes what dvclive's own next_step writes, file for file and byte for byte."""

from __future__ import annotations

from pathlib import Path

from dvclive import Live

from sim.ppo.algorithm import _log_row


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_log_row_writes_the_files_of_next_step(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rows = [{"policy_loss": -0.01 * i, "avg_wait_min": 1.0 / (i + 1), "val_cost": 5.0 + i} if i % 3 == 0
            else {"policy_loss": -0.01 * i, "avg_wait_min": 1.0 / (i + 1)} for i in range(7)]
    ours = Live("ours", resume=False, dvcyaml=None, save_dvc_exp=False, report=None)
    theirs = Live("theirs", resume=False, dvcyaml=None, save_dvc_exp=False, report=None)
    for row in rows:
        _log_row(ours, row)
        for k, v in row.items():
            theirs.log_metric(k, v)
        theirs.next_step()
        assert _files(tmp_path / "ours") == _files(tmp_path / "theirs")  # the summary too, at every step
    assert ours.step == theirs.step == len(rows)
    ours.end()
    theirs.end()
    mine, dvclives = _files(tmp_path / "ours"), _files(tmp_path / "theirs")
    assert "metrics.json" in mine and "plots/metrics/val_cost.tsv" in mine
    assert mine == dvclives
