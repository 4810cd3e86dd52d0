"""params.yaml validation (the whole file, and each data stage's view of it) and atomic outputs."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
import yaml

import config as params
from common import params as common_params
from common.errors import UserError
from common.io import atomic_outputs, read_matrix_csv, write_matrix_csv
from pipeline.schema import CleanView, DemandView, DownloadView, FitView, ZonesView
from tests import params as P
from tests.helpers import REPO

VIEWS = (DownloadView, CleanView, ZonesView, FitView, DemandView)


def test_repository_params_are_valid():
    p = params.load(REPO / "params.yaml")
    assert p.data.source == "sample" and p.fit.top_zones == 20 and p.alpha == 10


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("clean.bogus", 1, "unknown key 'clean.bogus'"),
        ("bogus_section", {}, "unknown key 'bogus_section'"),
        ("fit.top_zones", "20", "'fit.top_zones'"),
        ("fit.top_zones", "every", "'fit.top_zones'"),
        ("fit.top_zones", 1, "'fit.top_zones'.*greater than or equal to 2"),
        ("model.speed_mph", -3.0, "'model.speed_mph'"),
        ("model.distance", "euclid", "'model.distance'"),
        ("clean.trip_time_s", [7200, 60], "'clean.trip_time_s'.*low <= high"),
        ("clean.window", ["08:00", "09:00"], "unknown key 'clean.window'"),  # moved to demand.bins
        ("demand.bins", [["09:00", "08:00"]], "'demand.bins'.*bin 0 09:00-08:00 ends before it starts"),
        ("demand.bins", [["08:00:00", "08:00:30"]], "'demand.bins'.*30 s long; each bin must end at least one minute"),
        ("clean.holiday_cutoff", "22 Dec", "'clean.holiday_cutoff'.*YYYY-MM-DD"),
        ("data.month", 13, "'data.month'"),
        ("data.urls.trips", "ftp://x/{year}", "'data.urls.trips'.*http"),
        ("data.urls.trips", "https://x/{yr}.parquet", "'data.urls.trips'.*year"),
        ("data.source", "local", "data.local.trips, data.local.zones, data.local.lookup"),
        ("alpha", -1.0, "'alpha'"),
        ("alpha", float("inf"), "'alpha'.*finite number"),
        ("data.http.backoff_s", float("nan"), "'data.http.backoff_s'.*finite number"),
        ("clean.distance_mi", [0.1, float("inf")], "'clean.distance_mi.*finite number"),
        ("seed", 2**63, "'seed'.*less than 9223372036854775808"),
        # values that would crash late (a non-finite number) or ask for more than a machine holds
        ("sim.patience_s", float("inf"), "'sim.patience_s'.*finite number"),
        ("data.http.connect_timeout_s", float("inf"), "'data.http.connect_timeout_s'.*finite number"),
        ("eval.fleets", [1_000_000_000], r"'eval.fleets.0': at most 1,000,000 vehicles: a decision may move every "
                                         r"idle vehicle one at a time .* grow with the fleet"),
        ("sim.horizon_s", 1e11, "'sim.horizon_s'"),
        ("sim.horizon_s", 10**11, r"'sim.horizon_s': at most 31622400 s \(366 days\): the simulator counts steps, "
                                  r"arrival times and deadlines in 32-bit seconds.*memory grows with the horizon"),
        ("seed", 1e23, "'seed'"),
        ("seed", -1, "'seed'.*greater than or equal to 0"),
    ],
)
def test_invalid_values_name_the_key(path, value, message):
    with pytest.raises(UserError, match=message):
        params.validate(P.raw({path: value}))


def test_the_largest_seed_is_valid():
    assert params.validate(P.raw(seed=2**63 - 1)).seed == 2**63 - 1
    assert P.view(DownloadView, seed=2**63 - 1).seed == 2**63 - 1


@pytest.mark.parametrize("view", VIEWS, ids=lambda v: v.__name__)
def test_each_stage_view_reads_the_files_values_of_its_sections(view):
    whole = params.load(REPO / "params.yaml")
    mine = common_params.load(view, REPO / "params.yaml")
    assert set(type(mine).model_fields) <= set(type(whole).model_fields)
    for name in type(mine).model_fields:
        assert getattr(mine, name) == getattr(whole, name), name


@pytest.mark.parametrize("view, section", [
    (DownloadView, "data"), (CleanView, "clean"), (CleanView, "demand"), (ZonesView, "zones"), (FitView, "fit"),
    (DemandView, "model"),
])
def test_a_view_is_strict_in_its_sections_and_ignores_the_others(view, section):
    with pytest.raises(UserError, match=f"unknown key '{section}.bogus'"):
        P.view(view, {f"{section}.bogus": 1})
    with pytest.raises(UserError, match=f"missing key '{section}'"):
        common_params.validate(view, {k: v for k, v in P.raw().items() if k != section})
    # another package's section is not this stage's to check (python -m config checks the whole file)
    assert P.view(view, {"sim.bogus": 1, "report": "not a section"}) == P.view(view)


def test_a_params_file_refuses_infinities_and_nan_written_in_yaml(tmp_path):
    path, original = tmp_path / "params.yaml", (REPO / "params.yaml").read_text()
    for old, new in (("alpha: 10.0", "alpha: .inf"), ("backoff_s: 2.0", "backoff_s: .nan")):
        assert old in original
        path.write_text(original.replace(old, new, 1))
        with pytest.raises(UserError, match="finite number") as ei:
            params.load(path)
        assert "\n" not in str(ei.value)
    with pytest.raises(UserError, match=r"'data.http.backoff_s'.*finite number"):
        common_params.load(DownloadView, path)


def test_mixed_number_and_text_keys_are_found_and_refused(tmp_path):
    assert common_params.mixed_keys({"a": {"b": {1000: 1, "default": 2}}}) == "a.b"
    assert common_params.mixed_keys({"a": {"1000": 1, "default": 2}, "b": [1, {2: 3}]}) is None
    assert common_params.mixed_keys(P.raw()) is None
    path = P.write(tmp_path, {"sim.dispatch_ratio": {1000: 0.5, "default": 0.5}})
    with pytest.raises(UserError, match=r"'sim.dispatch_ratio': mixes number and text keys.*quote every key"):
        common_params.read_params(path)
    # checked on the whole file before any schema, so also by a stage whose view ignores the section
    with pytest.raises(UserError, match=r"'sim.dispatch_ratio': mixes number and text keys"):
        common_params.load(FitView, path)


def test_cli_exit_status(tmp_path):
    bad = P.write(tmp_path, {"fit.top_zone": 3})
    r = subprocess.run([sys.executable, "-m", "config", str(bad)], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2
    assert "unknown key 'fit.top_zone'" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "broken.yaml").write_text("seed: [unclosed\n")
    r = subprocess.run([sys.executable, "-m", "config", str(tmp_path / "broken.yaml")], cwd=REPO,
                       capture_output=True, text=True)
    assert r.returncode == 2 and "not valid YAML" in r.stderr


def test_atomic_outputs_all_or_nothing(tmp_path):
    a, b = tmp_path / "out" / "a.txt", tmp_path / "out" / "b.txt"
    a.parent.mkdir()
    a.write_text("old")
    with pytest.raises(ValueError):
        with atomic_outputs(a, b) as (ta, tb):
            ta.write_text("new")
            raise ValueError("stage failed half way")
    assert a.read_text() == "old" and not b.exists()
    assert sorted(p.name for p in a.parent.iterdir()) == ["a.txt"]
    with atomic_outputs(a, b) as (ta, tb):
        ta.write_text("new")
        tb.mkdir()
        (tb / "x").write_text("1")
    assert a.read_text() == "new" and (b / "x").read_text() == "1"
    with pytest.raises(RuntimeError, match="did not write"):
        with atomic_outputs(tmp_path / "never.txt"):
            pass


def test_matrix_csv_round_trip(tmp_path):
    m = np.array([[0.0, 1.5, np.inf], [np.nan, 0.0, 2.0], [3.0, 4.0, 0.0]])
    write_matrix_csv(tmp_path / "m.csv", [4, 12, 13], m)
    ids, back = read_matrix_csv(tmp_path / "m.csv")
    assert ids == [4, 12, 13]
    assert np.array_equal(back, m, equal_nan=True)
    (tmp_path / "bad.csv").write_text("origin,1,2\n1,0,1\n")
    with pytest.raises(UserError, match="square"):
        read_matrix_csv(tmp_path / "bad.csv")


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("seed: 0 ", "seed: 1\nseed: 0 ", r"line 6, column 1: not valid YAML: duplicate key 'seed'"),
        ("  bins:\n", '  bins: [["07:00", "09:00"]]\n  bins:\n', "duplicate key 'bins'"),
        ("holiday_cutoff: '2019-12-22'", "holiday_cutoff: 2019-02-30", r"'clean.holiday_cutoff'.*YYYY-MM-DD"),
        ("seed: 0 ", "seed: [1, 2 ", r"line \d+, column \d+: not valid YAML"),
    ],
)
def test_yaml_traps_are_one_line_errors(tmp_path, old, new, message):
    """Duplicate keys and invalid unquoted dates fail with a one-line message naming the file."""
    text = (REPO / "params.yaml").read_text()
    assert old in text
    bad = tmp_path / "params.yaml"
    bad.write_text(text.replace(old, new, 1))
    r = subprocess.run([sys.executable, "-m", "config", str(bad)], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert re.search(message, r.stderr), r.stderr
    assert r.stderr.startswith(f"error: {bad}") and r.stderr.count("\n") <= 2


def test_an_unquoted_valid_date_is_read_as_the_date():
    raw = P.raw({"clean.holiday_cutoff": "2019-12-22"})
    text = yaml.safe_dump(raw).replace("holiday_cutoff: '2019-12-22'", "holiday_cutoff: 2019-12-22")
    from common.params import StrictLoader

    assert params.validate(yaml.load(text, Loader=StrictLoader)).clean.holiday_cutoff == "2019-12-22"


@pytest.mark.parametrize("override", ["alpha=100", "ppo.seeds=5", "sim.patience_s=600", "ppo.profile=smoke",
                                      "fit.top_zones=all", "ray.address=auto", "eval.episodes=3",
                                      "ppo.sweep.fleet=600"])
def test_dvc_exp_run_set_param_changes_the_one_line_of_its_key(tmp_path, override):
    """`dvc exp run -S key=value` rewrites params.yaml through DVC's own YAML dumper; the file is kept in
    the layout that dumper writes, so the rewrite changes that key's line and nothing else."""
    from dvc.utils.hydra import apply_overrides

    original = (REPO / "params.yaml").read_text()
    path = tmp_path / "params.yaml"
    path.write_text(original)
    key, value = override.split("=")
    apply_overrides(path, [override])
    changed = [(a, b) for a, b in zip(original.splitlines(), path.read_text().splitlines()) if a != b]
    assert len(original.splitlines()) == len(path.read_text().splitlines())
    assert len(changed) == 1, changed
    assert changed[0][1].split("#")[0].strip() == f"{key.split('.')[-1]}: {value}"


def test_the_params_file_is_a_fixed_point_of_dvcs_rewrite(tmp_path):
    from dvc.utils.hydra import apply_overrides

    path = tmp_path / "params.yaml"
    path.write_text((REPO / "params.yaml").read_text())
    apply_overrides(path, ["alpha=" + str(yaml.safe_load(path.read_text())["alpha"])])
    assert path.read_text() == (REPO / "params.yaml").read_text()
