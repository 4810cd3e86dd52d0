"""Benchmark of the data stages on the full-size sample month, and of ``clean`` on twelve months.

Measures wall time and peak RSS of the ``clean``, ``fit`` and ``demand`` stages,
each run as its own process exactly as DVC runs it, and, on the same file, two
references for the cleaning filters: a straightforward pandas implementation
(read every column, boolean masks) and the same rules as one DuckDB SQL query
writing the same sorted columns. Then ``clean`` and the DuckDB query again, in
the same run, on ``--months`` sample months (``data.months`` 2019-01 to 2019-12 by
default: twelve files of ``--rows`` rows each; DuckDB reads the same twelve files,
each month's ``in_month`` rule its own, as ``clean`` does). Prints a table;
``--json PATH`` also writes the figures (``clean_1_month_s``, ``duckdb_1_month_s``,
``clean_12_months_s``, ``duckdb_12_months_s`` and the ``*_peak_mib`` of each).

    python benchmarks/bench_pipeline.py [--service yellow|fhvhv] [--rows N] [--months 12] [--work DIR] [--json PATH]

``--service fhvhv`` benchmarks the sample city's High Volume FHV edition instead (``data.service:
fhvhv``, ``--rows`` 20,000,000 a month by default, the ``clean.fhvhv`` rules on the pickup clock), beside a
DuckDB query of those rules; the pandas reference is the yellow one only (a 24-column month of 20 million
rows read whole would measure pandas' memory, not the rules). The HVFHV records begin in February 2019, so
its twelve months are 2019-02 to 2020-01; their run sets ``clean.holiday_cutoff`` to 2020-12-22 (both
``clean`` and DuckDB read it), since the default 2019-12-22 would leave January 2020 no rows.

The sample months are generated once into ``--work`` (default: a temp dir;
``one/`` and ``months/`` under it) by the ``download`` stage's sample source,
unless they are already there (twelve full-size months take minutes and over a gigabyte of
disk, 5.5 GB for HVFHV; docs/performance.md).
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
from common.params import load
from pipeline.schema import CleanView
p = load(CleanView).clean
lookup = pd.read_csv("data/raw/taxi_zone_lookup.csv")
zones = set(lookup.loc[lookup["Borough"] == "Manhattan", "LocationID"])
df = pd.read_parquet("data/raw/trips.parquet")
pu = df["tpep_pickup_datetime"]
tod = pu.dt.hour * 3600 + pu.dt.minute * 60 + pu.dt.second
bins = load(CleanView).demand.bin_seconds
a, b = bins[0][0], bins[-1][1]  # the span of demand.bins, the pickups clean keeps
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

# What both DuckDB references end with, once they have their months' ``files`` and ``bounds``, the funnel's
# ``steps`` (SQL conditions, in clean's order) and the columns ``kept`` (SQL, clean's names): one view over
# the months' files, the count after each step, the rows kept written sorted as clean sorts them.
_DUCKDB_FUNNEL = """
con = duckdb.connect()
# All files in one read_parquet (as a glob would); each row's month from its file.
case = lambda k: "CASE filename " + " ".join(f"WHEN '{x}' THEN TIMESTAMP '{b[k]}'" for x, b in zip(files, bounds))
listed = ", ".join(f"'{x}'" for x in files)
con.execute(f"CREATE VIEW trips AS SELECT * EXCLUDE (filename), {case(0)} END AS month_start, "
            f"{case(1)} END AS month_end FROM read_parquet([{listed}], filename=true)")
conds, cols = [], []
for name, cond in steps.items():
    conds.append(f"({cond})")
    cols.append(f"count(*) FILTER (WHERE {' AND '.join(conds)}) AS {name}")
# The window first (about 4% of the rows), as clean does: FILTER clauses over every row would
# evaluate every rule on all of them (4.6x slower at twelve months).
raw = con.execute("SELECT count(*) FROM trips").fetchone()[0]
row = con.execute(f"SELECT {', '.join(cols)} FROM trips WHERE {conds[0]}").fetchone()
counts = dict(zip(["raw", *steps], map(int, (raw, *row))))
con.execute(f\"\"\"COPY (SELECT {kept} FROM trips WHERE {' AND '.join(conds)}
    ORDER BY pickup, PULocationID, DOLocationID, dropoff, trip_distance)
    TO 'duckdb_clean.parquet' (FORMAT parquet, COMPRESSION zstd)\"\"\")
print("COUNTS " + json.dumps(counts))
"""


# The DuckDB reference (the tool users would otherwise pick): the same rules in one SQL
# query over the same parquet files (one per month, each with its own month for the in_month rule),
# the same funnel counts, the same columns written sorted the same way.
DUCKDB_REFERENCE = """
import csv, json
import duckdb
from common.params import load
from pipeline.schema import CleanView
p = load(CleanView).clean
# The months and their files as pipeline.tlc.trips_names lays them out (not imported: polars and
# pyarrow would count in DuckDB's memory).
manifest = json.load(open("data/raw/manifest.json"))
names = manifest.get("months") or [f"{manifest['year']:04d}-{manifest['month']:02d}"]
months = [(int(m[:4]), int(m[5:7])) for m in names]
files = ["data/raw/trips.parquet"] if len(names) == 1 else [f"data/raw/trips.parquet/{m}.parquet" for m in names]
bounds = [(f"{y:04d}-{m:02d}-01", f"{y + m // 12:04d}-{m % 12 + 1:02d}-01") for y, m in months]
with open("data/raw/taxi_zone_lookup.csv", newline="") as f:
    zones = sorted(int(r["LocationID"]) for r in csv.DictReader(f) if r["Borough"] == "Manhattan")
bins = load(CleanView).demand.bin_seconds
(a, b) = bins[0][0], bins[-1][1]  # the span of demand.bins, the pickups clean keeps
ints = lambda xs: ", ".join(str(int(x)) for x in xs)
cents = lambda c, xs: f"round({c} * 100)::BIGINT IN ({ints(round(x * 100) for x in xs)})"
rules = " AND ".join([
    f"date_diff('second', tpep_pickup_datetime, tpep_dropoff_datetime) BETWEEN {p.trip_time_s[0]} AND {p.trip_time_s[1]}",
    f"trip_distance BETWEEN {p.distance_mi[0]} AND {p.distance_mi[1]}",
    "fare_amount > 0", "total_amount > 0", f"RatecodeID IN ({ints(p.ratecodes)})",
    f"passenger_count BETWEEN {p.passengers[0]} AND {p.passengers[1]}",
    cents("mta_tax", p.mta_tax), cents("improvement_surcharge", p.improvement_surcharge),
    cents("congestion_surcharge", p.congestion_surcharge),
    "tpep_pickup_datetime >= month_start AND tpep_pickup_datetime < month_end"])
steps = {
    "window": f"(extract('epoch' FROM tpep_pickup_datetime::TIME)) >= {a} AND "
              f"(extract('epoch' FROM tpep_pickup_datetime::TIME)) < {b}",
    "manhattan": f"PULocationID IN ({ints(zones)}) AND DOLocationID IN ({ints(zones)})",
    "clean": rules,
    "before_holiday": f"tpep_pickup_datetime::DATE < DATE '{p.holiday_cutoff}'",
    "weekdays": f"isodow(tpep_pickup_datetime) - 1 IN ({ints(p.weekdays)})",
}
kept = \"\"\"tpep_pickup_datetime AS pickup, tpep_dropoff_datetime AS dropoff, PULocationID,
    DOLocationID, date_diff('second', tpep_pickup_datetime, tpep_dropoff_datetime) AS trip_time_s, trip_distance,
    tpep_pickup_datetime::DATE AS date, isodow(tpep_pickup_datetime) - 1 AS day_of_week\"\"\"
""" + _DUCKDB_FUNNEL


# The DuckDB reference of the High Volume FHV rules (clean.fhvhv, pipeline.clean_fhvhv) on the sample city's
# 24-column months, on the pickup clock: the same steps, counts and sorted columns as clean's.
DUCKDB_FHVHV_REFERENCE = """
import csv, json
import duckdb
from common.params import load
from pipeline.schema import CleanView
view = load(CleanView)
p, f = view.clean, view.clean.fhvhv
manifest = json.load(open("data/raw/manifest.json"))
assert manifest.get("service") == "fhvhv", "not a High Volume FHV download"
names = manifest.get("months") or [f"{manifest['year']:04d}-{manifest['month']:02d}"]
months = [(int(m[:4]), int(m[5:7])) for m in names]
files = ["data/raw/trips.parquet"] if len(names) == 1 else [f"data/raw/trips.parquet/{m}.parquet" for m in names]
bounds = [(f"{y:04d}-{m:02d}-01", f"{y + m // 12:04d}-{m % 12 + 1:02d}-01") for y, m in months]
with open("data/raw/taxi_zone_lookup.csv", newline="") as fh:
    zones = sorted(int(r["LocationID"]) for r in csv.DictReader(fh) if r["Borough"] == "Manhattan")
bins = view.demand.bin_seconds
(a, b) = bins[0][0], bins[-1][1]
ints = lambda xs: ", ".join(str(int(x)) for x in xs)
texts = lambda xs: ", ".join("'" + x + "'" for x in xs)
rules = [f"trip_time BETWEEN {f.trip_time_s[0]} AND {f.trip_time_s[1]}",
         f"trip_miles BETWEEN {f.trip_miles[0]} AND {f.trip_miles[1]}",
         f"hvfhs_license_num IN ({texts(f.companies)})"]
if f.exclude_shared_matched:
    rules.append("shared_match_flag <> 'Y'")
if f.exclude_access_a_ride:
    rules.append("access_a_ride_flag <> 'Y'")
rules.append("pickup_datetime >= month_start AND pickup_datetime < month_end")
steps = {
    "window": f"(extract('epoch' FROM pickup_datetime::TIME)) >= {a} AND "
              f"(extract('epoch' FROM pickup_datetime::TIME)) < {b}",
    "manhattan": f"PULocationID IN ({ints(zones)}) AND DOLocationID IN ({ints(zones)})",
    "clean": " AND ".join(rules),
    "before_holiday": f"pickup_datetime::DATE < DATE '{p.holiday_cutoff}'",
    "weekdays": f"isodow(pickup_datetime) - 1 IN ({ints(p.weekdays)})",
}
kept = \"\"\"pickup_datetime AS pickup, dropoff_datetime AS dropoff, PULocationID::INTEGER AS PULocationID,
    DOLocationID::INTEGER AS DOLocationID, trip_time::INTEGER AS trip_time_s, trip_miles AS trip_distance,
    pickup_datetime::DATE AS date, isodow(pickup_datetime) - 1 AS day_of_week\"\"\"
""" + _DUCKDB_FUNNEL

#: What --service changes: the default rows of a month, the first of the twelve months, the DuckDB query,
#: whether the pandas reference runs, and the params the several-month run overrides.
SERVICES = {
    "yellow": {"rows": 6_896_317, "first": (2019, 1), "duckdb": DUCKDB_REFERENCE, "pandas": True, "months_clean": {}},
    "fhvhv": {"rows": 20_000_000, "first": (2019, 2), "duckdb": DUCKDB_FHVHV_REFERENCE, "pandas": False,
              "months_clean": {"holiday_cutoff": "2020-12-22"}},
}


def timed(code: str) -> str:
    """``code`` wrapped to print its own wall time and peak RSS as ``BENCH {...}`` (see :data:`MEASURE`)."""
    return "import resource, time, json\nt0 = time.perf_counter()\n" + code + (
        'print("BENCH " + json.dumps({"wall_s": time.perf_counter() - t0,'
        ' "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))'
    )


def run_measured(code: str, arg: str | None, cwd: Path) -> tuple[dict, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-c", code] + ([arg] if arg else [])
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"{arg or 'reference'} failed:\n{r.stderr[-3000:]}")
    lines = r.stdout.splitlines()
    stats = json.loads(next(x for x in lines if x.startswith("BENCH "))[6:])
    return stats, r.stdout


def twelve_months(n: int, first: tuple[int, int] = (2019, 1)) -> list[str]:
    """``n`` months from ``first`` on (2019-01 ... 2019-12 for twelve from January 2019)."""
    start = first[0] * 12 + first[1] - 1
    return [f"{(start + k) // 12:04d}-{(start + k) % 12 + 1:02d}" for k in range(n)]


def prepare(work: Path, rows: int, months: list[str] | None = None, zones: bool = True, service: str = "yellow",
            clean: dict | None = None) -> dict | None:
    """Params and the sample city of ``service`` in ``work`` (``months``: ``data.months``, else the one default
    month; ``clean``: keys of the ``clean`` section to override); returns the generation's figures when it had
    to generate."""
    work.mkdir(parents=True, exist_ok=True)
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["data"]["source"] = "sample"
    params["data"]["service"] = service
    params["data"]["sample_rows" if service == "yellow" else "sample_rows_fhvhv"] = rows
    params["data"]["months"] = months
    params["clean"].update(clean or {})
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    manifest = work / "data" / "raw" / "manifest.json"
    stats = None
    have = json.loads(manifest.read_text()) if manifest.exists() else {}
    if not (have.get("rows") == rows and have.get("months") == (months if months and len(months) > 1 else None)
            and have.get("service", "yellow") == service):
        what = (f"{len(months)} sample months" if months else "the sample month") + f" ({service})"
        print(f"generating {what} ({rows:,} rows each) in {work} ...", file=sys.stderr)
        stats, _ = run_measured(MEASURE, "pipeline.download", work)
        print(f"  download (sample city): {stats['wall_s']:.1f} s, {stats['peak_rss_mib']:.0f} MiB", file=sys.stderr)
    if zones and not (work / "data" / "zones" / "zones.csv").exists():
        run_measured(MEASURE, "pipeline.zones", work)  # fit and demand read the zone table
    return stats


def funnel_counts(work: Path) -> dict:
    funnel = json.loads((work / "results" / "clean" / "funnel.json").read_text())
    return {s["name"]: s["rows"] for s in funnel["steps"]}


def ref_counts(out: str) -> dict:
    return json.loads(next(x for x in out.splitlines() if x.startswith("COUNTS "))[7:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--service", choices=sorted(SERVICES), default="yellow", help="data.service of the sample city")
    ap.add_argument("--rows", type=int, default=None,
                    help="rows of each sample month (default: yellow 6,896,317; fhvhv 20,000,000)")
    ap.add_argument("--months", type=int, default=12, help="months of the several-month run (0: none)")
    ap.add_argument("--work", type=Path, default=None, help="working directory (kept); default a temp dir")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    service = SERVICES[args.service]
    rows = args.rows if args.rows is not None else service["rows"]
    duckdb_reference = timed(service["duckdb"])
    root = args.work or Path(tempfile.mkdtemp(prefix="bench_pipeline_"))
    one, several = root / "one", root / "months"
    n = args.months
    try:
        prepare(one, rows, service=args.service)
        results = {"service": args.service, "rows": rows, "cpu_count": os.cpu_count()}
        for stage in ("clean", "fit", "demand"):
            stats, _ = run_measured(MEASURE, f"pipeline.{stage}", one)
            results[stage] = stats
        ours = funnel_counts(one)
        if service["pandas"]:
            stats, out = run_measured(timed(PANDAS_REFERENCE), None, one)
            results["pandas_reference_clean"] = stats
            results["counts_agree"] = ours == ref_counts(out)
        stats, out = run_measured(duckdb_reference, None, one)
        results["duckdb_reference_clean"] = stats
        results["duckdb_counts_agree"] = ours == ref_counts(out)
        # The figures' names in the results.
        results["clean_1_month_s"], results["clean_1_month_peak_mib"] = (
            results["clean"]["wall_s"], results["clean"]["peak_rss_mib"])
        results["duckdb_1_month_s"], results["duckdb_1_month_peak_mib"] = stats["wall_s"], stats["peak_rss_mib"]
        if service["pandas"]:
            pandas = results["pandas_reference_clean"]
            results["speedup_clean_vs_pandas"] = pandas["wall_s"] / results["clean"]["wall_s"]
            results["rss_ratio_pandas_vs_clean"] = pandas["peak_rss_mib"] / results["clean"]["peak_rss_mib"]
        if n > 1:
            months = twelve_months(n, service["first"])
            generated = prepare(several, rows, months, zones=False, service=args.service,
                                clean=service["months_clean"])
            results["months"] = months
            if service["months_clean"]:
                results["months_clean_params"] = service["months_clean"]
            if generated:
                results["generate_months"] = generated
            clean, _ = run_measured(MEASURE, "pipeline.clean", several)
            ours = funnel_counts(several)
            duck, out = run_measured(duckdb_reference, None, several)
            results[f"clean_{n}_months"], results[f"duckdb_reference_clean_{n}_months"] = clean, duck
            results[f"duckdb_{n}_months_counts_agree"] = ours == ref_counts(out)
            results[f"rows_{n}_months"] = ours["raw"]
            results[f"clean_{n}_months_s"], results[f"clean_{n}_months_peak_mib"] = clean["wall_s"], clean["peak_rss_mib"]
            results[f"duckdb_{n}_months_s"], results[f"duckdb_{n}_months_peak_mib"] = duck["wall_s"], duck["peak_rss_mib"]
    finally:
        if args.work is None:
            shutil.rmtree(root, ignore_errors=True)

    what = "sample month" if args.service == "yellow" else "sample month, High Volume FHV edition"
    print(f"\nData stages on the {what}, {rows:,} rows, {os.cpu_count()} cores")
    print(f"{'stage':<24}{'wall (s)':>10}{'peak RSS (MiB)':>16}")
    keys = ("clean", "fit", "demand", *(("pandas_reference_clean",) if service["pandas"] else ()),
            "duckdb_reference_clean")
    for key in keys:
        print(f"{key:<24}{results[key]['wall_s']:>10.2f}{results[key]['peak_rss_mib']:>16.0f}")
    print(f"clean against DuckDB: {results['clean_1_month_s'] / results['duckdb_1_month_s']:.2f}x the time, "
          f"{results['clean_1_month_peak_mib'] / results['duckdb_1_month_peak_mib']:.2f}x the memory; "
          f"funnel counts agree: {results['duckdb_counts_agree']}")
    if n > 1:
        print(f"\nclean on {n} sample months ({results['months'][0]} to {results['months'][-1]}), "
              f"{results[f'rows_{n}_months']:,} rows")
        for key in (f"clean_{n}_months", f"duckdb_reference_clean_{n}_months"):
            print(f"{key:<32}{results[key]['wall_s']:>10.2f}{results[key]['peak_rss_mib']:>16.0f}")
        print(f"clean against DuckDB: {results[f'clean_{n}_months_s'] / results[f'duckdb_{n}_months_s']:.2f}x the "
              f"time, {results[f'clean_{n}_months_peak_mib'] / results[f'duckdb_{n}_months_peak_mib']:.2f}x the "
              f"memory; funnel counts agree: {results[f'duckdb_{n}_months_counts_agree']}")
    if service["pandas"]:
        print(f"clean is {results['speedup_clean_vs_pandas']:.1f}x faster than the pandas reference, "
              f"with {results['rss_ratio_pandas_vs_clean']:.1f}x less memory; funnel counts agree: "
              f"{results['counts_agree']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")

if __name__ == "__main__":
    main()
