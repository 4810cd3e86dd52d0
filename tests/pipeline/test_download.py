"""The download stage: the three sources, atomic output, determinism, bad input.

The ``tlc`` source runs against the scripted local HTTP server of
tests/pipeline/test_http.py; the ``local`` source uses real files built in a temp dir
from ../shared/data/real; the ``sample`` source uses a stand-in generator (the
real one is exercised once, at its smallest size).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import types
import zipfile
from pathlib import Path

import polars as pl
import pytest
import yaml

from pipeline import download
from common.errors import UserError
from common.io import sha256_file
from common.params import validate
from pipeline.schema import DownloadView
from tests import params as P
from tests.helpers import REAL_DIR, REPO, requires_real
from tests.pipeline.test_http import closed_port, real_files, server  # noqa: F401  (fixtures)

FAST_HTTP = {"connect_timeout_s": 2.0, "read_timeout_s": 2.0, "retries": 3, "backoff_s": 0.001}
OUT_FILES = ("trips.parquet", "taxi_zones.zip", "taxi_zone_lookup.csv", "manifest.json")
SHAPEFILE = REAL_DIR / "taxi_zones" / "taxi_zones.shp"


def raw_params(**data) -> dict:
    """The repository's params.yaml with ``data`` keys replaced."""
    return P.raw({f"data.{key}": value for key, value in data.items()})


def view(raw: dict) -> DownloadView:
    """The download stage's view of ``raw``, as the stage loads it."""
    return validate(DownloadView, raw)


def params(**data) -> DownloadView:
    return view(raw_params(**data))


def stage(tmp_path: Path, p, **kw) -> dict:
    return download.run(p, raw_dir=tmp_path / "data" / "raw", cache_dir=tmp_path / "data" / "cache", **kw)


def outputs(raw_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(raw_dir.iterdir())}


def no_raw(tmp_path: Path) -> bool:
    """No data/raw and no temporary sibling left behind."""
    data = tmp_path / "data"
    return not (data / "raw").exists() and not list(data.glob(".raw*"))


# ------------------------------------------------------------------------ tlc
def tlc_params(srv, real_files, *actions_by_file: tuple[str, list[str]], **http):  # noqa: F811
    """Serve the real files; point data.urls at the server (trips by year/month template)."""
    script = dict(actions_by_file)
    srv.add("/trip-data/yellow_tripdata_2019-11.parquet", real_files["trips"], *script.get("trips", []))
    srv.add("/misc/taxi_zones.zip", real_files["zones"], *script.get("zones", []))
    srv.add("/misc/taxi_zone_lookup.csv", real_files["lookup"], *script.get("lookup", []))
    urls = {"trips": srv.url("/trip-data/yellow_tripdata_{year:04d}-{month:02d}.parquet"),
            "fhvhv_trips": srv.url("/trip-data/fhvhv_tripdata_{year:04d}-{month:02d}.parquet"),
            "zones": srv.url("/misc/taxi_zones.zip"), "lookup": srv.url("/misc/taxi_zone_lookup.csv")}
    return raw_params(source="tlc", year=2019, month=11, urls=urls, http={**FAST_HTTP, **http})


@requires_real
@pytest.mark.realdata
def test_tlc_downloads_all_three_with_manifest(server, real_files, tmp_path):  # noqa: F811
    man = stage(tmp_path, view(tlc_params(server, real_files)))
    raw = tmp_path / "data" / "raw"
    assert sorted(p.name for p in raw.iterdir()) == sorted(OUT_FILES)
    assert man == json.loads((raw / "manifest.json").read_text())
    assert (man["source"], man["year"], man["month"]) == ("tlc", 2019, 11)
    bodies = {"trips.parquet": real_files["trips"], "taxi_zones.zip": real_files["zones"],
              "taxi_zone_lookup.csv": real_files["lookup"]}
    assert [f["name"] for f in man["files"]] == list(bodies)
    for f in man["files"]:
        assert (raw / f["name"]).read_bytes() == bodies[f["name"]]
        assert f["bytes"] == len(bodies[f["name"]]) and f["sha256"] == sha256_file(raw / f["name"])
    assert man["files"][0]["url"].endswith("/trip-data/yellow_tripdata_2019-11.parquet")
    assert not list((tmp_path / "data" / "cache").glob("*.part*"))
    assert pl.read_parquet(raw / "trips.parquet").height == 10_000


@requires_real
@pytest.mark.realdata
def test_tlc_cut_transfer_is_resumed_in_the_stage(server, real_files, tmp_path):  # noqa: F811
    raw = tlc_params(server, real_files, ("trips", ["cut"]), ("zones", ["cut", "500"]))
    stage(tmp_path, view(raw), sleep=lambda s: None)
    assert (tmp_path / "data/raw/trips.parquet").read_bytes() == real_files["trips"]
    assert (tmp_path / "data/raw/taxi_zones.zip").read_bytes() == real_files["zones"]
    ranges = [r for r, _ in server.requests("/trip-data/yellow_tripdata_2019-11.parquet")]
    assert ranges[0] is None and ranges[1].startswith("bytes=")


@requires_real
@pytest.mark.realdata
def test_tlc_404_names_url_and_leaves_no_raw(server, real_files, tmp_path):  # noqa: F811
    raw = tlc_params(server, real_files, ("trips", ["404"]))
    with pytest.raises(UserError) as ei:
        stage(tmp_path, view(raw))
    msg = str(ei.value)
    assert "data.urls.trips" in msg and "HTTP 404" in msg and "yellow_tripdata_2019-11.parquet" in msg
    assert "2019-11" in msg  # the hint names the month asked for
    assert no_raw(tmp_path)


@requires_real
@pytest.mark.realdata
def test_tlc_failure_keeps_previous_raw_untouched(server, real_files, tmp_path):  # noqa: F811
    old = tmp_path / "data" / "raw"
    old.mkdir(parents=True)
    (old / "manifest.json").write_text('{"old": true}\n')
    raw = tlc_params(server, real_files, ("lookup", ["html"]))
    with pytest.raises(UserError, match=r"data\.urls\.lookup .*zone lookup lacks column"):
        stage(tmp_path, view(raw))
    assert outputs(old) == {"manifest.json": b'{"old": true}\n'}
    assert not list((tmp_path / "data").glob(".raw*"))


@requires_real
@pytest.mark.realdata
def test_tlc_html_instead_of_parquet_is_rejected(server, real_files, tmp_path):  # noqa: F811
    raw = tlc_params(server, real_files, ("trips", ["html"]))
    with pytest.raises(UserError, match=r"data\.urls\.trips .*expected a parquet trips file"):
        stage(tmp_path, view(raw))
    assert no_raw(tmp_path)


@pytest.mark.parametrize("where", ["closed-port", "unresolvable"])
def test_tlc_without_network_fails_fast_naming_alternatives(where, tmp_path, monkeypatch):
    monkeypatch.setenv("NO_PROXY", "*")
    base = f"http://127.0.0.1:{closed_port()}" if where == "closed-port" else "http://nonexistent.invalid"
    urls = {"trips": base + "/t_{year}_{month}.parquet", "fhvhv_trips": base + "/f_{year}_{month}.parquet", "zones": base + "/z.zip", "lookup": base + "/l.csv"}
    slow = {"connect_timeout_s": 10.0, "read_timeout_s": 60.0, "retries": 4, "backoff_s": 2.0}  # the defaults
    t0 = time.monotonic()
    with pytest.raises(UserError) as ei:
        stage(tmp_path, params(source="tlc", urls=urls, http=slow))
    assert time.monotonic() - t0 < 3.0
    msg = str(ei.value)
    assert "network unreachable" in msg and "data.source=sample" in msg and "data.source=local" in msg
    assert no_raw(tmp_path)


# ---------------------------------------------------------------------- local
@pytest.fixture
def local_files(tmp_path, real_files):  # noqa: F811
    """Real trips parquet, lookup, zone zip and a loose shapefile, in tmp_path/in."""
    d = tmp_path / "in"
    (d / "shape").mkdir(parents=True)
    (d / "trips.parquet").write_bytes(real_files["trips"])
    (d / "lookup.csv").write_bytes(real_files["lookup"])
    (d / "zones.zip").write_bytes(real_files["zones"])
    for ext in ("shp", "shx", "dbf", "prj"):
        shutil.copyfile(SHAPEFILE.with_suffix(f".{ext}"), d / "shape" / f"nyc_zones.{ext}")
    return d


def local_raw(d: Path, zones: str = "shape/nyc_zones.shp", **over) -> dict:
    loc = {"trips": str(d / "trips.parquet"), "zones": str(d / zones), "lookup": str(d / "lookup.csv")}
    loc.update(over)
    return raw_params(source="local", year=2019, month=11, local=loc)


@requires_real
@pytest.mark.realdata
def test_local_shapefile_is_zipped_deterministically(local_files, tmp_path):
    man = stage(tmp_path, view(local_raw(local_files)))
    z = tmp_path / "data/raw/taxi_zones.zip"
    with zipfile.ZipFile(z) as zf:
        infos = zf.infolist()
    names = ["taxi_zones.dbf", "taxi_zones.prj", "taxi_zones.shp", "taxi_zones.shx"]
    assert [i.filename for i in infos] == names and {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
    with zipfile.ZipFile(z) as zf:
        assert zf.read("taxi_zones.shp") == SHAPEFILE.read_bytes()
    assert man["files"][1]["members"] == names and man["files"][1]["path"].endswith("nyc_zones.shp")
    first = outputs(tmp_path / "data/raw")
    # New mtimes on the inputs must not change a byte of the output.
    for p in (local_files / "shape").iterdir():
        os.utime(p, (1_000_000_000, 1_000_000_000))
    stage(tmp_path, view(local_raw(local_files)))
    assert outputs(tmp_path / "data/raw") == first


@requires_real
@pytest.mark.realdata
def test_local_zip_is_copied_and_readable_by_geopandas(local_files, tmp_path):
    man = stage(tmp_path, view(local_raw(local_files, zones="zones.zip")))
    raw = tmp_path / "data/raw"
    assert (raw / "taxi_zones.zip").read_bytes() == (local_files / "zones.zip").read_bytes()
    assert (raw / "trips.parquet").read_bytes() == (local_files / "trips.parquet").read_bytes()
    assert man["source"] == "local" and man["files"][0]["path"] == str(local_files / "trips.parquet")
    import geopandas as gpd

    assert len(gpd.read_file(raw / "taxi_zones.zip")) == 263


@requires_real
@pytest.mark.realdata
def test_local_zipped_shapefile_reads_like_the_original(local_files, tmp_path):
    stage(tmp_path, view(local_raw(local_files)))
    import geopandas as gpd

    zipped = gpd.read_file(tmp_path / "data/raw/taxi_zones.zip")
    assert len(zipped) == 263 and zipped.crs.to_epsg() == 2263


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


@requires_real
@pytest.mark.realdata
@pytest.mark.parametrize(
    "case, param, pattern",
    [
        ("trips missing", "data.local.trips", "trips parquet not found"),
        ("trips truncated", "data.local.trips", "truncated"),
        ("trips is csv", "data.local.trips", "expected a parquet trips file"),
        ("trips is dir", "data.local.trips", "expected a file"),
        ("zones wrong kind", "data.local.zones", r"expected a shapefile \(\.shp\) or a zip"),
        ("zones zip not zip", "data.local.zones", "expected a zip of the taxi-zone shapefile"),
        ("zones zip without shp", "data.local.zones", "holds no shapefile"),
        ("shp without dbf", "data.local.zones", r"lacks nyc_zones\.dbf"),
        ("shp not a shapefile", "data.local.zones", "not a shapefile"),
        ("lookup missing column", "data.local.lookup", "lacks column.*service_zone"),
        ("lookup missing", "data.local.lookup", "not found"),
    ],
)
def test_local_bad_input_names_the_param(case, param, pattern, local_files, tmp_path):
    d, over = local_files, {}
    if case == "trips missing":
        (d / "trips.parquet").unlink()
    elif case == "trips truncated":
        _truncate(d / "trips.parquet")
    elif case == "trips is csv":
        shutil.copyfile(d / "lookup.csv", d / "trips.parquet")
    elif case == "trips is dir":
        over["trips"] = str(d / "shape")
    elif case == "zones wrong kind":
        over["zones"] = str(d / "lookup.csv")
    elif case == "zones zip not zip":
        shutil.copyfile(d / "lookup.csv", d / "bad.zip")
        over["zones"] = str(d / "bad.zip")
    elif case == "zones zip without shp":
        with zipfile.ZipFile(d / "bad.zip", "w") as zf:
            zf.writestr("readme.txt", "no shapes here")
        over["zones"] = str(d / "bad.zip")
    elif case == "shp without dbf":
        (d / "shape" / "nyc_zones.dbf").unlink()
    elif case == "shp not a shapefile":
        shutil.copyfile(d / "lookup.csv", d / "shape" / "nyc_zones.shp")
    elif case == "lookup missing column":
        text = (d / "lookup.csv").read_text().replace('"service_zone"', '"svc"')
        (d / "lookup.csv").write_text(text)
    elif case == "lookup missing":
        over["lookup"] = str(d / "nope.csv")
    with pytest.raises(UserError, match=pattern) as ei:
        stage(tmp_path, view(local_raw(d, **over)))
    assert str(ei.value).startswith(param)
    assert no_raw(tmp_path)


def test_check_lookup_rejects_non_integer_ids(tmp_path):
    p = tmp_path / "l.csv"
    p.write_text("LocationID,Borough,Zone,service_zone\n1,Manhattan,A,Yellow Zone\nx,Queens,B,Boro Zone\n")
    with pytest.raises(UserError, match="LocationID has non-integer values"):
        download.check_lookup(p, "lookup")
    p.write_text("LocationID,Borough,Zone,service_zone\n")
    with pytest.raises(UserError, match="no rows"):
        download.check_lookup(p, "lookup")


# --------------------------------------------------------------------- sample
def _write_tiny_city(out: Path) -> None:
    """Small but valid stand-ins for the generator's three files (no real data needed)."""
    pl.DataFrame({"PULocationID": [1, 2], "DOLocationID": [2, 1]}).write_parquet(out / "trips.parquet")
    with zipfile.ZipFile(out / "taxi_zones.zip", "w") as zf:
        for ext in ("shp", "shx", "dbf"):  # a fixed time stamp: a deterministic generator's bytes, in any second
            zf.writestr(zipfile.ZipInfo(f"taxi_zones.{ext}", date_time=(1980, 1, 1, 0, 0, 0)), b"stub")
    lookup = "LocationID,Borough,Zone,service_zone\n1,Manhattan,A,Yellow Zone\n"
    (out / "taxi_zone_lookup.csv").write_text(lookup)


@pytest.fixture
def fake_samplecity(monkeypatch):
    """Put a stand-in for pipeline.samplecity.generate into the stage; it records its calls."""
    calls = []
    mod = types.SimpleNamespace()
    mod.behaviour = "ok"

    def generate(out_dir: Path, *, rows: int, seed: int, year: int, month: int) -> dict:
        calls.append({"rows": rows, "seed": seed, "year": year, "month": month})
        if mod.behaviour == "fail":
            raise RuntimeError("generator crashed")
        _write_tiny_city(out_dir)
        if mod.behaviour == "bad parquet":
            (out_dir / "trips.parquet").write_bytes(b"not parquet at all")
        return {"rows": rows, "seed": seed, "trips": str(out_dir / "trips.parquet"),
                "files": [out_dir.resolve() / "taxi_zones.zip"], "zones": 2}

    mod.generate = generate
    mod.calls = calls
    monkeypatch.setattr(download, "generate", generate)
    return mod


def test_sample_source_calls_generator_and_writes_manifest(fake_samplecity, tmp_path):
    raw = raw_params(source="sample", sample_rows=12_345, year=2019, month=12)
    raw["seed"] = 7
    man = stage(tmp_path, view(raw))
    assert fake_samplecity.calls == [{"rows": 12_345, "seed": 7, "year": 2019, "month": 12}]
    rawdir = tmp_path / "data" / "raw"
    assert sorted(p.name for p in rawdir.iterdir()) == sorted(OUT_FILES)
    assert (man["source"], man["seed"], man["rows"]) == ("sample", 7, 12_345)
    # The generator's facts are kept, with the temporary directory replaced by the final one.
    assert man["generator"]["trips"] == str(rawdir / "trips.parquet")
    assert man["generator"]["files"] == [str(rawdir / "taxi_zones.zip")] and man["generator"]["zones"] == 2
    assert [f["sha256"] for f in man["files"]] == [sha256_file(rawdir / f["name"]) for f in man["files"]]
    first = outputs(rawdir)
    stage(tmp_path, view(raw))
    assert outputs(rawdir) == first


@pytest.mark.parametrize("behaviour, exc, pattern", [
    ("fail", RuntimeError, "generator crashed"),
    ("bad parquet", UserError, "samplecity output trips.parquet: expected a parquet"),
])
def test_sample_failure_leaves_no_raw(behaviour, exc, pattern, fake_samplecity, tmp_path):
    fake_samplecity.behaviour = behaviour
    with pytest.raises(exc, match=pattern):
        stage(tmp_path, params(source="sample"))
    assert no_raw(tmp_path)


def test_real_samplecity(tmp_path):
    p = params(source="sample", sample_rows=10_000)
    man = stage(tmp_path, p)
    first = outputs(tmp_path / "data/raw")
    assert man["rows"] == 10_000 and len(man["files"]) == 3
    stage(tmp_path, p)
    assert outputs(tmp_path / "data/raw") == first


# ----------------------------------------------------------------- subprocess
def run_stage(cwd: Path, raw: dict) -> subprocess.CompletedProcess:
    (cwd / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    env = {**os.environ, "PYTHONPATH": str(REPO), "NO_PROXY": "127.0.0.1,localhost", "no_proxy": "127.0.0.1"}
    return subprocess.run([sys.executable, "-m", "pipeline.download", "--params", "params.yaml"],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


@requires_real
@pytest.mark.realdata
def test_cli_local_twice_is_byte_identical(local_files, tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    raw = local_raw(local_files)
    r = run_stage(work, raw)
    assert r.returncode == 0, r.stderr
    first = outputs(work / "data/raw")
    man = json.loads(first["manifest.json"])
    assert man["source"] == "local" and [f["name"] for f in man["files"]] == list(OUT_FILES[:3])
    r = run_stage(work, raw)
    assert r.returncode == 0, r.stderr
    assert outputs(work / "data/raw") == first


@requires_real
@pytest.mark.realdata
def test_cli_tlc_twice_is_byte_identical(server, real_files, tmp_path):  # noqa: F811
    work = tmp_path / "work"
    work.mkdir()
    raw = tlc_params(server, real_files, ("trips", ["cut"]))
    r = run_stage(work, raw)
    assert r.returncode == 0, r.stderr
    first = outputs(work / "data/raw")
    assert first["trips.parquet"] == real_files["trips"]
    man = json.loads(first["manifest.json"])
    assert man["source"] == "tlc" and man["files"][2]["url"] == server.url("/misc/taxi_zone_lookup.csv")
    r = run_stage(work, raw)
    assert r.returncode == 0, r.stderr
    assert outputs(work / "data/raw") == first
    assert len(server.requests("/misc/taxi_zones.zip")) == 2  # really downloaded twice


def test_cli_bad_input_exits_2_with_one_line(tmp_path):
    missing = str(tmp_path / "nope.parquet")
    raw = raw_params(source="local", local={"trips": missing, "zones": missing, "lookup": missing})
    r = run_stage(tmp_path, raw)
    assert r.returncode == 2
    assert r.stderr.startswith("error: data.local.trips: trips parquet not found") and missing in r.stderr
    assert "Traceback" not in r.stderr and no_raw(tmp_path)


def test_a_local_path_that_is_not_a_regular_file_is_named_for_what_it_is(tmp_path):
    from pipeline.download import _local_path

    with pytest.raises(UserError, match=r"data.local.trips: expected a file \(trips\), got a directory"):
        _local_path(str(tmp_path), "data.local.trips", "trips")
    with pytest.raises(UserError, match=r"got a device, pipe or socket, not a regular file: /dev/zero"):
        _local_path("/dev/zero", "data.local.trips", "trips")
