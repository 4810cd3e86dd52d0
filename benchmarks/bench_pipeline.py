"""Benchmark of the data stages on the full-size sample month.

Measures wall time and peak RSS of the ``clean``, ``fit`` and ``demand`` stages,
each run as its own process exactly as DVC runs it, and, on the same file, two
references for the cleaning filters: a straightforward pandas implementation
(read every column, boolean masks) and the same rules as one DuckDB SQL query
writing the same sorted columns. Prints a table; ``--json PATH`` also
writes the figures.

    python benchmarks/bench_pipeline.py [--rows 6896317] [--work DIR] [--json PATH]

The sample month is generated once into ``--work`` (default: a temp dir) by the
``download`` stage's sample source, unless it is already there.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]

# Runs a module as __main__ in a fresh interpreter and reports its own wall time and peak RSS.
MEASURE = """
import resource, runpy, sys, time, json
module = sys.argv[1]
sys.argv = [module]  # the stage sees no extra arguments, as under DVC
t = time.perf_counter()
runpy.run_module(module, run_name="__main__")
print("BENCH " + json.dumps({"wall_s": time.perf_counter() - t,
      "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

# The pandas reference: the same filters, written the obvious way.
PANDAS_REFERENCE = """
import datetime as dt, json, sys
import pandas as pd
import config as P
p = P.load().clean
lookup = pd.read_csv("data/raw/taxi_zone_lookup.csv")
zones = set(lookup.loc[lookup["Borough"] == "Manhattan", "LocationID"])
df = pd.read_parquet("data/raw/trips.parquet")
pu = df["tpep_pickup_datetime"]
tod = pu.dt.hour * 3600 + pu.dt.minute * 60 + pu.dt.second
a, b = [t.hour * 3600 + t.minute * 60 for t in p.window_times]
counts = {"raw": len(df)}
m = (tod >= a) & (tod < b); counts["window"] = int(m.sum())
m &= df["PULocationID"].isin(zones) & df["DOLocationID"].isin(zones); counts["manhattan"] = int(m.sum())
secs = (df["tpep_dropoff_datetime"] - pu).dt.total_seconds()
cents = lambda c: (df[c] * 100).round()
m &= secs.between(*p.trip_time_s) & df["trip_distance"].between(*p.distance_mi)
m &= (df["fare_amount"] > 0) & (df["total_amount"] > 0) & df["RatecodeID"].isin(p.ratecodes)
m &= df["passenger_count"].between(*p.passengers)
m &= cents("mta_tax").isin([round(x * 100) for x in p.mta_tax])
m &= cents("improvement_surcharge").isin([round(x * 100) for x in p.improvement_surcharge])
m &= cents("congestion_surcharge").isin([round(x * 100) for x in p.congestion_surcharge])
m &= (pu >= pd.Timestamp(2019, 12, 1)) & (pu < pd.Timestamp(2020, 1, 1)); counts["clean"] = int(m.sum())
m &= pu.dt.date < dt.date.fromisoformat(p.holiday_cutoff); counts["before_holiday"] = int(m.sum())
m &= pu.dt.weekday.isin(p.weekdays); counts["weekdays"] = int(m.sum())
df[m].to_parquet("pandas_clean.parquet")
print("COUNTS " + json.dumps(counts))
"""

# The DuckDB reference (issue 10: the tool users would otherwise pick): the same rules in one SQL
# query over the same parquet, the same funnel counts, the same columns written sorted the same way.
DUCKDB_REFERENCE = """
import csv, json
import duckdb
import config as P
p = P.load().clean
with open("data/raw/taxi_zone_lookup.csv", newline="") as f:
    zones = sorted(int(r["LocationID"]) for r in csv.DictReader(f) if r["Borough"] == "Manhattan")
(a, b) = [t.hour * 3600 + t.minute * 60 + t.second for t in p.window_times]
ints = lambda xs: ", ".join(str(int(x)) for x in xs)
cents = lambda c, xs: f"round({c} * 100)::BIGINT IN ({ints(round(x * 100) for x in xs)})"
rules = " AND ".join([
    f"date_diff('second', tpep_pickup_datetime, tpep_dropoff_datetime) BETWEEN {p.trip_time_s[0]} AND {p.trip_time_s[1]}",
    f"trip_distance BETWEEN {p.distance_mi[0]} AND {p.distance_mi[1]}",
    "fare_amount > 0", "total_amount > 0", f"RatecodeID IN ({ints(p.ratecodes)})",
    f"passenger_count BETWEEN {p.passengers[0]} AND {p.passengers[1]}",
    cents("mta_tax", p.mta_tax), cents("improvement_surcharge", p.improvement_surcharge),
    cents("congestion_surcharge", p.congestion_surcharge),
    "tpep_pickup_datetime >= TIMESTAMP '2019-12-01' AND tpep_pickup_datetime < TIMESTAMP '2020-01-01'"])
steps = {
    "window": f"(extract('epoch' FROM tpep_pickup_datetime::TIME)) >= {a} AND "
              f"(extract('epoch' FROM tpep_pickup_datetime::TIME)) < {b}",
    "manhattan": f"PULocationID IN ({ints(zones)}) AND DOLocationID IN ({ints(zones)})",
    "clean": rules,
    "before_holiday": f"tpep_pickup_datetime::DATE < DATE '{p.holiday_cutoff}'",
    "weekdays": f"isodow(tpep_pickup_datetime) - 1 IN ({ints(p.weekdays)})",
}
con = duckdb.connect()
con.execute("CREATE VIEW trips AS SELECT * FROM read_parquet('data/raw/trips.parquet')")
conds, cols = [], ["count(*) AS raw"]
for name, cond in steps.items():
    conds.append(f"({cond})")
    cols.append(f"count(*) FILTER (WHERE {' AND '.join(conds)}) AS {name}")
row = con.execute(f"SELECT {', '.join(cols)} FROM trips").fetchone()
counts = dict(zip(["raw", *steps], map(int, row)))
con.execute(f\"\"\"COPY (SELECT tpep_pickup_datetime AS pickup, tpep_dropoff_datetime AS dropoff, PULocationID,
    DOLocationID, date_diff('second', tpep_pickup_datetime, tpep_dropoff_datetime) AS trip_time_s, trip_distance,
    tpep_pickup_datetime::DATE AS date, isodow(tpep_pickup_datetime) - 1 AS day_of_week
    FROM trips WHERE {' AND '.join(conds)}
    ORDER BY pickup, PULocationID, DOLocationID, dropoff, trip_distance)
    TO 'duckdb_clean.parquet' (FORMAT parquet, COMPRESSION zstd)\"\"\")
print("COUNTS " + json.dumps(counts))
"""


def timed(code: str) -> str:
    """``code`` wrapped to print its own wall time and peak RSS as ``BENCH {...}`` (see :data:`MEASURE`)."""
    return "import resource, time, json\nt0 = time.perf_counter()\n" + code + (
        'print("BENCH " + json.dumps({"wall_s": time.perf_counter() - t0,'
        ' "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))'
    )


def run_measured(code: str, arg: str | None, cwd: Path) -> tuple[dict, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-c", code] + ([arg] if arg else [])
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{arg or 'reference'} failed:\n{r.stderr[-3000:]}")
    lines = r.stdout.splitlines()
    stats = json.loads(next(x for x in lines if x.startswith("BENCH "))[6:])
    return stats, r.stdout


def prepare(work: Path, rows: int) -> None:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["data"]["source"] = "sample"
    params["data"]["sample_rows"] = rows
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    manifest = work / "data" / "raw" / "manifest.json"
    if not (manifest.exists() and json.loads(manifest.read_text()).get("rows") == rows):
        print(f"generating the sample month ({rows:,} rows) in {work} ...", file=sys.stderr)
        stats, _ = run_measured(MEASURE, "pipeline.download", work)
        print(f"  download (sample city): {stats['wall_s']:.1f} s, {stats['peak_rss_mib']:.0f} MiB", file=sys.stderr)
    if not (work / "data" / "zones" / "zones.csv").exists():
        run_measured(MEASURE, "pipeline.zones", work)  # fit and demand read the zone table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=6_896_317)
    ap.add_argument("--work", type=Path, default=None, help="working directory (kept); default a temp dir")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_pipeline_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        prepare(work, args.rows)
        results = {"rows": args.rows, "cpu_count": os.cpu_count()}
        for stage in ("clean", "fit", "demand"):
            stats, _ = run_measured(MEASURE, f"pipeline.{stage}", work)
            results[stage] = stats
        funnel = json.loads((work / "results" / "clean" / "funnel.json").read_text())
        ours = {s["name"]: s["rows"] for s in funnel["steps"]}
        stats, out = run_measured(timed(PANDAS_REFERENCE), None, work)
        ref_counts = json.loads(next(x for x in out.splitlines() if x.startswith("COUNTS "))[7:])
        results["pandas_reference_clean"] = stats
        results["counts_agree"] = ours == ref_counts
        stats, out = run_measured(timed(DUCKDB_REFERENCE), None, work)
        duck_counts = json.loads(next(x for x in out.splitlines() if x.startswith("COUNTS "))[7:])
        results["duckdb_reference_clean"] = stats
        results["duckdb_counts_agree"] = ours == duck_counts
        # The names for the figures (one month here; twelve need data.months, not built yet).
        results["clean_1_month_s"], results["clean_1_month_peak_mib"] = (
            results["clean"]["wall_s"], results["clean"]["peak_rss_mib"])
        results["duckdb_1_month_s"], results["duckdb_1_month_peak_mib"] = stats["wall_s"], stats["peak_rss_mib"]
        pandas = results["pandas_reference_clean"]
        results["speedup_clean_vs_pandas"] = pandas["wall_s"] / results["clean"]["wall_s"]
        results["rss_ratio_pandas_vs_clean"] = pandas["peak_rss_mib"] / results["clean"]["peak_rss_mib"]
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)

    print(f"\nData stages on the sample month, {args.rows:,} rows, {os.cpu_count()} cores")
    print(f"{'stage':<24}{'wall (s)':>10}{'peak RSS (MiB)':>16}")
    for key in ("clean", "fit", "demand", "pandas_reference_clean", "duckdb_reference_clean"):
        print(f"{key:<24}{results[key]['wall_s']:>10.2f}{results[key]['peak_rss_mib']:>16.0f}")
    print(f"clean against DuckDB: {results['clean_1_month_s'] / results['duckdb_1_month_s']:.2f}x the time, "
          f"{results['clean_1_month_peak_mib'] / results['duckdb_1_month_peak_mib']:.2f}x the memory; "
          f"funnel counts agree: {results['duckdb_counts_agree']}")
    print(f"clean is {results['speedup_clean_vs_pandas']:.1f}x faster than the pandas reference, "
          f"with {results['rss_ratio_pandas_vs_clean']:.1f}x less memory; funnel counts agree: {results['counts_agree']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
