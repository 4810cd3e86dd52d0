"""End to end: the whole DVC pipeline on the sample city, from a fresh copy, on small settings.

One workspace is built for the module: a 400,000-row month (the full calibrated 8-9 AM
window, fewer rows outside it), PPO on its smoke profile, two test episodes, a two-alpha
sweep. The tests check the paper's facts, that a second ``dvc repro`` does nothing, that
forced reruns give byte-identical outputs, bad-input behaviour of the stage commands,
both reports in Chromium, and that ``dvc exp run -S alpha=...`` reruns only what
depends on alpha.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil

import numpy as np
import polars as pl
import pytest
import torch

from common.io import sha256_file
from tests.browser import inspect_dvc_plots, inspect_report
from tests.helpers import CHROMIUM, PAPER_DIR, requires_chromium
from tests.workspace import audit_env, dvc, make_workspace, run

pytestmark = pytest.mark.slow

ROWS = 400_000
SMALL = {
    "data.sample_rows": ROWS,
    "ppo.profile": "smoke",
    "ppo.sweep.alphas": [1.0, 100.0],
    "ppo.sweep.iterations": 2,
    "ppo.seeds": 2,  # the across-seed statistics need two (the default's, written here so that the test keeps them)
    "eval.episodes": 2,
}
PAPER_FUNNEL = pl.read_csv(PAPER_DIR / "cleaning_funnel_dec2019.csv")["rows_remaining"].to_list()
PAPER_TOP20 = pl.read_csv(PAPER_DIR / "zone_demand_8to9am_weekdays_dec1to21_2019.csv")["LocationID"].head(20).to_list()
DATA_OUTPUTS = [
    "data/raw/trips.parquet", "data/raw/taxi_zones.zip", "data/raw/taxi_zone_lookup.csv", "data/raw/manifest.json",
    "data/clean/trips.parquet", "results/clean/funnel.json", "results/clean/daily_counts.csv",
    "data/zones/zones.csv", "results/zones/summary.json", "results/zones/shapes.geojson",
    "results/fit/zones.csv", "results/fit/daily_means.csv", "results/fit/qq.csv", "results/fit/selected_zones.json",
    "results/fit/holdout.json", "results/fit/bins.csv",
    "data/model/arrival_rate_per_s.csv", "data/model/mean_interarrival_s.csv", "data/model/mean_trip_time_s.csv",
    "data/model/distance_miles.csv", "data/model/travel_time_s.csv", "data/model/zones.csv", "data/model/model.json",
    "reports/fits.html",
]


AUDIT_LOG = "reads.log"  # the files each stage read (tests/audit/sitecustomize.py), outside the workspace


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    root = make_workspace(tmp_path_factory.mktemp("e2e"), SMALL)
    dvc("repro", "report_fits", cwd=root, extra_env=audit_env(root, root.parent / AUDIT_LOG))
    return root


def checksums(root):
    return {p: sha256_file(root / p) for p in DATA_OUTPUTS}


def test_consistency_sample_city_keeps_the_facts_it_was_built_from(ws):
    """Consistency check, not evidence: the sample city was generated to give these numbers.

    Evidence that the pipeline recovers such facts from real files is in the
    real-data tests (``tests/realdata.py``, skipped without ``../shared``).
    """
    funnel = json.loads((ws / "results/clean/funnel.json").read_text())
    rows = [s["rows"] for s in funnel["steps"]]
    assert rows[0] == ROWS
    for ours, paper in zip(rows[1:5], PAPER_FUNNEL[1:5]):
        assert abs(ours - paper) <= 0.01 * paper
    selection = json.loads((ws / "results/fit/selected_zones.json").read_text())
    assert sorted(selection["zones"]) == sorted(PAPER_TOP20)
    model = json.loads((ws / "data/model/model.json").read_text())
    assert abs(model["expected_arrivals_per_10h"] - 46_377) <= 0.02 * 46_377
    assert model["source"] == "sample" and len(model["days"]) == 15
    zones = json.loads((ws / "results/zones/summary.json").read_text())
    assert zones["network_zones"] == 64 and zones["outside_network"] == [103, 153, 202]


def test_second_repro_does_nothing_and_forced_rerun_is_byte_identical(ws):
    before = checksums(ws)
    status = dvc("status", "report_fits", cwd=ws).stdout
    assert "up to date" in status, status
    again = dvc("repro", "report_fits", cwd=ws).stdout
    assert "Running stage" not in again, again
    dvc("repro", "--force", "report_fits", cwd=ws)
    assert checksums(ws) == before


def test_stage_commands_fail_cleanly_on_bad_input(ws, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(ws, bad, ignore=shutil.ignore_patterns(".dvc", ".git"))
    trips = bad / "data/raw/trips.parquet"
    trips.write_bytes(trips.read_bytes()[:100_000])
    for out in ("data/clean/trips.parquet", "results/clean/funnel.json"):
        (bad / out).unlink()
    r = run(["python", "-m", "pipeline.clean"], cwd=bad, check=False)
    assert r.returncode == 2
    assert "data/raw/trips.parquet" in r.stderr and "truncated" in r.stderr and "Traceback" not in r.stderr
    assert not (bad / "data/clean/trips.parquet").exists() and not (bad / "results/clean/funnel.json").exists()
    # A zone file without the borough's zones.
    params = (bad / "params.yaml").read_text().replace("borough: Manhattan", "borough: Atlantis")
    (bad / "params.yaml").write_text(params)
    r = run(["python", "-m", "pipeline.zones"], cwd=bad, check=False)
    assert r.returncode == 2 and "no zones in borough 'Atlantis'" in r.stderr


@requires_chromium
def test_fits_report_renders_offline(ws, tmp_path):
    report = inspect_report(ws / "reports/fits.html", tmp_path / "fits.png")
    assert report["requests"] == [], "the report fetched something"
    assert report["scroll_width"] <= report["width"] == 1400  # its tables fit a 1,400-pixel window
    assert report["errors"] == []
    assert report["images"] and all(i["ok"] and i["w"] > 100 for i in report["images"])
    assert len(report["svgs"]) >= 8 and all(s["w"] > 100 and s["marks"] > 10 for s in report["svgs"])
    assert (tmp_path / "fits.png").stat().st_size > 50_000


@pytest.fixture(scope="module")
def full(ws):
    dvc("repro", cwd=ws, extra_env=audit_env(ws, ws.parent / AUDIT_LOG))
    return ws


def temp_prefixes(declared: list[str]) -> list[str]:
    """Where common.io.atomic_outputs writes an output before renaming it (``dir/.stem.tmpPID...``), where
    it moves the old version aside until the new set is in place (``dir/.stem.oldPID...``, deleted then),
    and the work area where a training run of an output folder trains until it has finished
    (``dir/.training/name/``, common.contracts.training.work_stem)."""
    return [os.path.join(os.path.dirname(d), f".{os.path.splitext(os.path.basename(d))[0]}.{tag}")
            for d in declared for tag in ("tmp", "old")] + \
        [os.path.join(os.path.dirname(d.rstrip("/")), ".training", os.path.basename(d.rstrip("/"))) + "/"
         for d in declared]


def test_every_stage_reads_only_what_its_deps_declare(full):
    """The files each stage opened under ``dvc repro`` (imports included) are covered by its deps.

    A stage may also read its own outputs (a persistent checkpoint) and params.yaml (its params).
    """
    problems = undeclared_reads(full, full.parent / AUDIT_LOG)
    assert not problems, "\n".join(problems)


def undeclared_reads(full, log) -> list[str]:
    """The files a stage of the workspace ``full`` read (``log``, tests/audit) that its deps do not declare."""
    import yaml

    stages = yaml.safe_load((full / "dvc.yaml").read_text())["stages"]
    by_module: dict[str, list[str]] = {}
    for name, st in stages.items():
        by_module.setdefault(st["cmd"].split()[2], []).append(name)
    reads: dict[str, set[str]] = {}
    for line in log.read_text().splitlines():
        module, path = line.split("\t", 1)
        reads.setdefault(module, set()).add(path)
    assert set(by_module) <= set(reads), f"stages that logged nothing: {set(by_module) - set(reads)}"
    ignored = (".git/", ".dvc/", "tests/audit/", ".gitignore", ".dvcignore")  # DVCLive reads the repo config
    problems = []
    for module, names in by_module.items():
        declared = ["params.yaml"]
        for name in names:
            st = stages[name]
            declared += list(st.get("deps", []))
            for key in ("outs", "metrics", "plots"):
                declared += [next(iter(o)) if isinstance(o, dict) else o for o in st.get(key, [])]
        for path in sorted(reads[module]):
            rel = os.path.relpath(path, full)
            if rel.startswith("..") or rel.startswith(ignored) or "__pycache__" in rel:
                continue
            if rel.startswith(tuple(temp_prefixes(declared))):
                continue  # the stage reading back what it is writing
            if not any(rel == d or rel.startswith(d.rstrip("/") + "/") for d in declared):
                problems.append(f"{names}: reads {rel}")
    return problems


def test_lambda_of_the_20_zones_is_the_published_matrix(ws):
    """lambda_ij = N_ij / 54,000 = 1 / entry on all 348 published pairs of the paper's 20 zones, to float precision."""
    import numpy as np
    import pandas as pd

    from common.contracts import demand_model

    model = demand_model.read(ws / "data/model")
    ids = list(model.zone_ids)
    entry = pd.read_csv(PAPER_DIR / "mean_interarrival_s_63_zones.csv", index_col=0).loc[ids, [str(i) for i in ids]]
    entry = entry.to_numpy(dtype=float)
    published = ~np.isnan(entry) & ~np.eye(len(ids), dtype=bool)
    assert published.sum() == 348
    np.testing.assert_allclose(model.rate[published], 1.0 / entry[published], rtol=1e-12, atol=0)
    assert (model.rate[~published] == 0).all()


def test_results_of_every_policy_and_the_sweep(full):
    met = json.loads((full / "results/evaluate/metrics.json").read_text())
    for fleet in ("1000", "600"):
        assert set(met["fleets"][fleet]) == {"PPO", "MaxWeight", "BackPressure", "Proportional", "CostSensitive", "FluidLP", "None"}
        ppo = met["fleets"][fleet]["PPO"]
        assert ppo["episodes"] == 2 and ppo["arrivals"] > 40_000
        # one entry per training seed, and the pooled figure is their mean (equal episodes per seed)
        assert [s["seed"] for s in ppo["seeds"]] == [0, 1] == ppo["across_seeds"]["seeds"]
        assert ppo["avg_wait_min"] == pytest.approx(np.mean([s["avg_wait_min"] for s in ppo["seeds"]]), abs=2e-6)
        assert set(ppo["across_seeds"]["vs_baseline"]) == {"total_wait_min", "avg_wait_min", "evmt_miles"}
    paper = {f: met["fleets"][f]["None"]["paper_episode"] for f in ("1000", "600")}
    assert paper["1000"]["arrivals"] == 46_377  # the paper's test episode, drawn as the authors did
    assert paper["1000"]["avg_wait_min"] == pytest.approx(181.76, rel=0.005)  # the authors' simulator's None
    assert met["other_network"]["distance"] == "haversine" and "PPO" not in met["other_network"]["fleets"]["1000"]
    summary = json.loads((full / "results/evaluate/summary.json").read_text())
    assert set(summary["1000"]["PPO"]) == {"avg_wait_min", "evmt_miles"}
    sweep = json.loads((full / "results/sweep/metrics.json").read_text())
    assert list(sweep["alphas"]) == ["1", "100"] and sweep["fleet"] == 1000
    # alpha 1, under the top-level 10, fine-tunes the train stage's first seed (the smoke profile's one
    # iteration); alpha 100 trains from scratch (ppo.sweep.iterations: 2)
    assert sweep["settings"]["start"] == {"1": "warm", "100": "scratch"}
    warm, cold = (json.loads((full / f"models/sweep/alpha_{a}/fleet_1000/seed_0/config.json").read_text()) for a in (1, 100))
    kept = torch.load(full / "models/ppo/fleet_1000/seed_0/policy.pt", weights_only=True)["iteration"]
    assert warm["init"]["iteration"] == kept and warm["config"]["iterations"] == 1
    assert "init" not in cold and cold["config"]["iterations"] == 2
    for fleet in (1000, 600):
        for seed in (0, 1):
            assert (full / f"models/ppo/fleet_{fleet}/seed_{seed}/policy.pt").exists()
            assert (full / f"dvclive/train/fleet_{fleet}/seed_{seed}/plots/metrics/policy_loss.tsv").exists()
    assert "up to date" in dvc("status", cwd=full).stdout


@requires_chromium
def test_results_report_renders_offline(full, tmp_path):
    report = inspect_report(full / "reports/results.html", tmp_path / "results.png")
    assert report["requests"] == [] and report["errors"] == []
    assert len(report["images"]) >= 4 and all(i["ok"] and i["w"] > 100 for i in report["images"])
    assert len(report["svgs"]) >= 6 and all(s["w"] > 100 and s["marks"] > 10 for s in report["svgs"])
    html = (full / "reports/results.html").read_text()
    assert "PPO(10)" in html and "MaxWeight" in html and "α trade-off" in html
    assert "PPO across training seeds" in html and "P(PPO &lt; MaxWeight)" in html


def test_dvc_plots_overlay_the_seeds_and_draw_offline(full, tmp_path):
    """`dvc plots show` as a user runs it: no warnings, a page that loads nothing from the network (the
    committed template carries Vega inline), and each chart drawing every training seed and MaxWeight."""
    out = dvc("plots", "show", "-o", str(tmp_path / "plots"), cwd=full)
    assert "WARNING" not in out.stdout + out.stderr and "ERROR" not in out.stdout + out.stderr, out.stderr
    page = tmp_path / "plots" / "index.html"
    html = page.read_text()
    assert "cdn.jsdelivr" not in html and "<script src" not in html
    validation = list(csv.DictReader(io.StringIO((full / "reports/curves/validation.tsv").read_text()), delimiter="\t"))
    assert {(r["fleet"], r["series"]) for r in validation} == {
        (f, s) for f in ("1000", "600") for s in ("seed 0", "seed 1", "MaxWeight")}
    if CHROMIUM is None:
        pytest.skip("headless Chromium not installed (apt install chromium)")
    shown = inspect_dvc_plots(page, tmp_path / "plots.png")
    assert shown["requests"] == [] and shown["errors"] == []
    assert len(shown["charts"]) == 8 and all(c["drawn"] and c["w"] > 300 and c["h"] > 200 for c in shown["charts"])


def test_the_readmes_dvc_exp_show_fits_120_columns(full):
    """The README's `dvc exp show` command, as written there, prints PPO's wait and EVMT at both fleets in a
    table of at most 120 columns with no cell cut short."""
    import shlex

    from tests.helpers import REPO

    line = next(ln for ln in (REPO / "README.md").read_text().splitlines() if ln.startswith("dvc exp show"))
    args = shlex.split(line.split("#")[0])[1:]
    out = dvc(*args, "--no-pager", cwd=full, extra_env={"COLUMNS": "120"}).stdout
    assert out.strip() and max(len(ln) for ln in out.splitlines()) <= 120, out
    assert "…" not in out, out
    for column in ("1000.PPO.avg_wait_min", "1000.PPO.evmt_miles", "600.PPO.avg_wait_min", "600.PPO.evmt_miles",
                   "alpha"):
        assert column in out, out


def test_an_edit_of_one_layer_leaves_the_other_layers_stages_up_to_date(full):
    """A comment added to the simulator's schema reruns the simulator's stages only; one added to a data
    stage's module, that stage and what follows it only."""
    def changed() -> set[str]:
        out = json.loads(dvc("status", "--json", cwd=full).stdout or "{}")
        return set(out)

    schema = full / "sim" / "schema.py"
    text = schema.read_text()
    try:
        schema.write_text(text + "# an edit of the simulator's schema\n")
        assert changed() == {"train", "evaluate", "sweep", "readings"}
    finally:
        schema.write_text(text)
    fit = full / "pipeline" / "fit.py"
    text = fit.read_text()
    try:
        fit.write_text(text + "# an edit of the fit stage\n")
        assert changed() == {"fit", "demand"}  # the first of the data stages affected; DVC lists no downstream
    finally:
        fit.write_text(text)
    assert changed() == set()


def test_alpha_experiment_reruns_only_what_depends_on_alpha(full):
    out = dvc("exp", "run", "-S", "alpha=100", cwd=full).stdout
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    # The sweep too: below the top-level alpha it fine-tunes the train stage's policy (ppo.sweep.warm_start).
    assert ran == {"train", "evaluate", "sweep", "report_results"}, out
    sweep = json.loads((full / "results/sweep/metrics.json").read_text())
    assert sweep["settings"]["start"] == {"1": "warm", "100": "main"}
    # The sweep's alpha = 100 row is the train stage's first seed itself, on the same test episodes.
    first = json.loads((full / "results/evaluate/metrics.json").read_text())["fleets"]["1000"]["PPO"]["seeds"][0]
    for key in ("avg_wait_min", "evmt_miles", "rebalance_trips"):
        assert sweep["alphas"]["100"][key] == first[key], key
    rows = list(csv.DictReader(io.StringIO(dvc("exp", "show", "--csv", cwd=full).stdout)))
    exp = [r for r in rows if r["Experiment"]]
    assert len(exp) == 1, rows
    base = [r for r in rows if not r["Experiment"] and r["rev"] != "workspace"]
    assert base, rows
    float(base[0]["1000.MaxWeight.avg_wait_min"])  # the commit has a baseline to compare with (committed metrics)
    for fleet in ("1000", "600"):
        for key in ("PPO.avg_wait_min", "PPO.evmt_miles", "MaxWeight.avg_wait_min"):
            float(exp[0][f"{fleet}.{key}"])  # a number, recorded with the experiment
    assert exp[0]["alpha"] == "100"


def test_a_fleet_relative_to_the_fluid_bound_runs_through_train_and_evaluate(full):
    out = dvc("exp", "run", "-S", 'eval.fleets=["1.25x"]', "-S", "sim.dispatch_ratio=0.5", cwd=full).stdout
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert {"train", "evaluate", "report_results"} <= ran, out
    met = json.loads((full / "results/evaluate/metrics.json").read_text())
    (size,) = met["settings"]["fleet_sizes"].values()
    assert list(met["fleets"]) == [str(size)]
    assert (full / f"models/ppo/fleet_{size}/seed_0/policy.pt").exists()
    # 1.25 times a bound of about 530 vehicles (the paper's demand and distances), rounded up.
    assert 620 <= size <= 700, size
    assert "Given as <code>1.25x</code>" in (full / "reports/results.html").read_text()


def test_replay_of_the_recorded_trips_reruns_only_the_evaluation(full):
    # with their recorded trip times too (the default, t_ij, runs on a real month in test_real_months.py)
    out = dvc("exp", "run", "-S", "eval.arrivals=replay", "-S", "eval.replay_trip_time=recorded", cwd=full).stdout
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert ran == {"evaluate", "report_results"}, out
    met = json.loads((full / "results/evaluate/metrics.json").read_text())
    rep = met["replay"]
    assert rep["synthetic"] is True and rep["episodes"] == len(rep["days"]) > 0
    assert rep["trip_time"] == "recorded" and rep["trip_time_s"]["recorded_mean"] > 0
    for fleet in met["fleets"]:
        assert set(rep["fleets"][fleet]) == set(met["fleets"][fleet])  # every policy, PPO included
        assert len(rep["fleets"][fleet]["PPO"]["seeds"]) == 2
        ranks = rep["rankings"][fleet]["avg_wait_min"]
        assert sorted(ranks["poisson"]) == sorted(ranks["replay"]) == sorted(met["fleets"][fleet])
    html = (full / "reports/results.html").read_text()
    assert "Recorded trips against the Poisson model" in html and "these recorded trips are synthetic" in html
    assert "Each replayed passenger rides its recorded trip time" in html


def test_hourly_bins_run_through_the_pipeline(tmp_path_factory):
    """demand.bins hourly over the morning rise, 06:00 to 10:00: clean keeps the span, fit tests every
    zone and bin, demand writes one rate matrix per bin and their mean, and the fits report shows the
    day; PPO trains and every policy is evaluated over the 4-hour episode, with waits per bin of
    arrival. (Four bins run every multi-bin path; the whole 16-hour day took 2.5 min of the suite.)"""
    from common.contracts import demand_model

    day = {"demand.bins": "06:00..10:00/60m", "sim.horizon_s": 4 * 3600, "ppo.seeds": 1,
           "ppo.sweep.alphas": [10.0]}
    root = make_workspace(tmp_path_factory.mktemp("hourly"), {**SMALL, **day})
    dvc("repro", cwd=root)
    funnel = json.loads((root / "results/clean/funnel.json").read_text())
    assert funnel["window"] == ["06:00", "10:00"] and len(funnel["bins"]) == 4
    bins = pl.read_csv(root / "results/fit/bins.csv")
    assert bins.height == 64 * 4 and bins["start"].unique().len() == 4
    model = demand_model.read(root / "data/model")
    assert model.n_bins == 4 and model.span_s == 4 * 3600 and model.bins[0] == (6 * 3600, 7 * 3600)
    np.testing.assert_allclose(model.rate, demand_model.mean_rate(model.bins, model.bin_rates), rtol=1e-12)
    assert len(model.info["expected_arrivals_per_bin"]) == 4
    assert demand_model.read_recorded(root / "data/model").window_s == 4 * 3600
    html = (root / "reports/fits.html").read_text()
    assert "Time bins: the day's demand and per-bin fits" in html and "hour-of-day profile measured" in html
    met = json.loads((root / "results/evaluate/metrics.json").read_text())
    assert met["settings"]["horizon_s"] == 4 * 3600 and len(met["settings"]["model"]["bins_fluid_bound"]["bins"]) == 4
    for fleet in met["fleets"].values():
        for name in ("PPO", "MaxWeight", "None"):
            by_bin = fleet[name]["by_bin"]
            assert len(by_bin["avg_wait_min"]) == 4, name
            # every passenger arrives in one bin: the bins' arrivals add up to the episode's
            assert sum(by_bin["arrivals"]) == pytest.approx(fleet[name]["arrivals"]), name
    settings = json.loads(next((root / "models/ppo").glob("fleet_*/seed_0/summary.json")).read_text())
    assert settings["state"]["decisions"] == 2 * 2 * 144  # smoke: 2 iterations of 2 episodes of 144 decisions
    assert "up to date" in dvc("status", cwd=root).stdout


def test_the_hvfhv_sample_city_on_the_request_clock_runs_through_the_pipeline(tmp_path_factory):
    """data.service fhvhv on the sample city, demand.arrival_time request, small settings: every stage under
    dvc repro (each reading only its declared deps), model.json naming the service and the clock, the fits
    report's wait-to-pickup section, the results report; about a minute (no Ray: ray.workers 1)."""
    hvfhv = {"data.service": "fhvhv", "demand.arrival_time": "request", "data.sample_rows_fhvhv": 30_000,
             "ppo.profile": "smoke", "ppo.seeds": 1, "eval.episodes": 1, "ppo.sweep.alphas": [10.0],
             "sim.horizon_s": 3600, "eval.policies": ["PPO", "MaxWeight", "None"], "ray.workers": 1}
    root = make_workspace(tmp_path_factory.mktemp("hvfhv"), hvfhv)
    log = root.parent / "hvfhv_reads.log"
    dvc("repro", cwd=root, extra_env=audit_env(root, log))
    problems = undeclared_reads(root, log)  # a training run's work area counts as its own (temp_prefixes)
    assert not problems, "\n".join(problems)
    manifest = json.loads((root / "data/raw/manifest.json").read_text())
    assert manifest["service"] == "fhvhv" and manifest["generator"]["edition"] == "fhvhv"
    model = json.loads((root / "data/model/model.json").read_text())
    assert (model["service"], model["arrival_time"], model["layouts"]) == ("fhvhv", "request", {"2019-12": "24-column"})
    assert json.loads((root / "results/clean/waits.json").read_text())["available"] is True
    settings = json.loads((root / "results/evaluate/metrics.json").read_text())["settings"]["model"]
    assert (settings["service"], settings["arrival_time"]) == ("fhvhv", "request")
    fits = (root / "reports/fits.html").read_text()
    assert "High Volume FHV" in fits and '<h2 id="waits">' in fits and "synthetic" in fits
    assert (root / "reports/results.html").stat().st_size > 10_000
    # the companies' own waits beside the simulated ones: the model zones' mean of waits.json, every policy
    results = (root / "reports/results.html").read_text()
    section = results[results.index('<h2 id="observed">'):]
    assert '<a href="#observed">' in results and "these observed waits are synthetic" in section
    met = json.loads((root / "results/evaluate/metrics.json").read_text())
    zones = {z["LocationID"]: z for z in json.loads((root / "results/clean/waits.json").read_text())["zones"]}
    model = [zones[z] for z in met["settings"]["zones"] if z in zones and zones[z]["waits"]]
    mean_min = sum(z["mean_s"] * z["waits"] for z in model) / sum(z["waits"] for z in model) / 60
    assert f"<b>{mean_min:,.2f} min</b> on average from request" in section
    for fleet, fm in met["fleets"].items():
        assert f"fleet {fleet}: policy" in section
        for name, m in fm.items():
            assert f"{m['avg_wait_min'] / mean_min:,.2f}×" in section, name
    assert "up to date" in dvc("status", cwd=root).stdout
