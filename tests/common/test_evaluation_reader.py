"""The reader of the evaluation's outputs (common.contracts.evaluation.read): a damaged file is one line naming it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.contracts import evaluation
from common.errors import UserError


def _outputs(out):
    met, _, episodes, npz, _ = evaluation.paths(out)
    out.mkdir()
    met.write_text(json.dumps({"fleets": {}, "settings": {}}))
    episodes.write_text("fleet,policy\n1000,MaxWeight\n")
    np.savez(npz, p=np.arange(10_000, dtype=np.int32))
    return npz


def test_a_whole_set_reads_and_a_truncated_or_random_sample_paths_file_is_one_line_naming_it(tmp_path):
    npz = _outputs(tmp_path / "ok")
    assert evaluation.read(tmp_path / "ok").paths["p"].sum() == 10_000 * 9_999 // 2
    data = npz.read_bytes()
    for name, damaged in (("truncated", data[: len(data) // 2]), ("random", np.random.default_rng(0).bytes(4096))):
        npz.write_bytes(damaged)
        with pytest.raises(UserError, match=r"sample_paths\.npz: not a readable set of sample paths") as ei:
            evaluation.read(tmp_path / "ok")
        assert "\n" not in str(ei.value), name


def test_the_fits_report_refuses_a_data_set_whose_replacement_was_interrupted(tmp_path, monkeypatch):
    """A stage killed between the renames of its outputs leaves a journal by the first one: the fits report's
    reader refuses the half-replaced set in one line instead of drawing it."""
    from common import paths
    from common.contracts import fits
    from common.outputs import journal_path

    monkeypatch.chdir(tmp_path)
    for first in (paths.CLEAN_TRIPS, paths.ZONES_TABLE, paths.FIT_ZONES):
        first.parent.mkdir(parents=True, exist_ok=True)
        journal = journal_path([first])
        journal.write_text("{}")
        with pytest.raises(UserError, match=r"half replaced .* rerun that stage") as ei:
            fits.read()
        assert str(journal) in str(ei.value) and "\n" not in str(ei.value)
        journal.unlink()
