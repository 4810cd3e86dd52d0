"""Zones stage errors name the user's file, not only its copy in data/raw.

The stage reads ``data/raw/taxi_zones.zip`` and ``data/raw/taxi_zone_lookup.csv``; the user
fixes ``data.local.zones`` / ``data.local.lookup`` (or looks at ``data.urls.*``), so a message
names those as the download manifest records them. The manifest is not a DVC dep of zones
(its outputs do not depend on it), so a run that succeeds must not read it.
"""

from __future__ import annotations

import json
import zipfile

import geopandas as gpd
import pytest
from shapely.geometry import box

from common.contracts.fits import DISTANCE_COLUMNS
from pipeline import zones
from tests import params as P
from tests.helpers import REPO, stage_error
from tests.tlcfixtures import write_lookup
from tests.workspace import audit_env, run

RAW_ZONES, RAW_LOOKUP = "data/raw/taxi_zones.zip", "data/raw/taxi_zone_lookup.csv"
USER_SHP = "/home/me/nyc/nyc_zones.shp"
USER_LOOKUP = "/home/me/nyc/lookup.csv"
X0, Y0 = 985000.0, 210000.0  # Midtown, in EPSG:2263 feet


def write_zone_zip(out, features, crs="EPSG:2263", id_column="LocationID"):
    """(LocationID, geometry) features as a zipped shapefile."""
    gdf = gpd.GeoDataFrame({id_column: [f[0] for f in features]}, geometry=[f[1] for f in features], crs=crs)
    shp = out.parent / "shape" / "taxi_zones.shp"
    shp.parent.mkdir(exist_ok=True)
    gdf.to_file(shp)
    with zipfile.ZipFile(out, "w") as z:
        for p in sorted(shp.parent.iterdir()):
            z.write(p, p.name)
    return out


def manifest(source: str) -> dict:
    if source == "local":  # the user named a .shp, which download zipped
        zones_entry = {"path": USER_SHP, "members": ["taxi_zones.dbf", "taxi_zones.shp", "taxi_zones.shx"]}
        lookup_entry = {"path": USER_LOOKUP}
    else:
        zones_entry = {"url": "https://tlc.example/taxi_zones.zip"}
        lookup_entry = {"url": "https://tlc.example/l.csv"}
    return {"source": source, "year": 2019, "month": 12, "files": [
        {"name": "taxi_zones.zip", **zones_entry}, {"name": "taxi_zone_lookup.csv", **lookup_entry}]}


@pytest.fixture
def stage_dir(tmp_path, monkeypatch):
    """params.yaml, a lookup and a local-source manifest; the tests write data/raw/taxi_zones.zip."""
    P.write(tmp_path)
    (tmp_path / "data/raw").mkdir(parents=True)
    write_lookup(tmp_path / RAW_LOOKUP)
    (tmp_path / "data/raw/manifest.json").write_text(json.dumps(manifest("local")))
    monkeypatch.chdir(tmp_path)
    return tmp_path


ZONES_LABEL = f"data.local.zones ({USER_SHP}, zipped into {RAW_ZONES})"
LOOKUP_LABEL = f"data.local.lookup ({USER_LOOKUP}, copied to {RAW_LOOKUP})"


@pytest.mark.filterwarnings("ignore:'crs' was not provided")  # the "no CRS" case writes one on purpose
@pytest.mark.parametrize("case, message", [
    ("not a zip", f"{ZONES_LABEL}: zone file is not a valid zip archive"),
    ("no LocationID", f"{ZONES_LABEL}: zone file has no LocationID column"),
    ("no CRS", f"{ZONES_LABEL}: zone file has no coordinate reference system"),
    ("non-integer ids", f"{ZONES_LABEL}: column LocationID has non-integer values, e.g. ['x']"),
    ("no borough shapes",
     f"{ZONES_LABEL}: no shapes for the 21 zones of borough 'Manhattan' in {LOOKUP_LABEL}"),
    ("unknown borough", f"{LOOKUP_LABEL}: no zones in borough 'Atlantis' (param 'borough')"),
    ("lookup lacks Borough", f"{LOOKUP_LABEL}: zone lookup lacks column(s) Borough"),
])
def test_zone_errors_name_the_users_file(stage_dir, capsys, case, message):
    zip_path, square = stage_dir / RAW_ZONES, box(X0, Y0, X0 + 1000, Y0 + 1000)
    if case == "not a zip":
        zip_path.write_bytes(b"PK\x03\x04 but no more")
    elif case == "no LocationID":
        write_zone_zip(zip_path, [(236, square)], id_column="zone_no")
    elif case == "no CRS":
        write_zone_zip(zip_path, [(236, square)], crs=None)
    elif case == "non-integer ids":
        write_zone_zip(zip_path, [("x", square)])
    elif case == "no borough shapes":
        write_zone_zip(zip_path, [(132, square)])
    else:
        write_zone_zip(zip_path, [(236, square)])
        if case == "unknown borough":
            P.write(stage_dir, borough="Atlantis")
        else:
            (stage_dir / RAW_LOOKUP).write_text("LocationID,Zone,service_zone\n236,x,Yellow Zone\n")
    assert stage_error(zones.main, capsys).startswith(f"error: {message}")


def test_zone_errors_name_the_url_of_a_tlc_download(stage_dir, capsys):
    (stage_dir / "data/raw/manifest.json").write_text(json.dumps(manifest("tlc")))
    (stage_dir / RAW_ZONES).write_bytes(b"<html>moved</html>")
    err = stage_error(zones.main, capsys)
    url = "https://tlc.example/taxi_zones.zip"
    assert err.startswith(f"error: data.urls.zones ({url}, downloaded to {RAW_ZONES}): ")


def test_without_a_manifest_errors_name_the_copy(stage_dir, capsys):
    (stage_dir / "data/raw/manifest.json").unlink()
    (stage_dir / RAW_ZONES).write_bytes(b"junk")
    err = stage_error(zones.main, capsys)
    assert err.startswith(f"error: {RAW_ZONES}: zone file is not a valid zip archive")


def test_a_zones_run_that_succeeds_reads_no_manifest(stage_dir):
    """The manifest is not among the zones stage's DVC deps, so only an error may read it."""
    write_zone_zip(stage_dir / RAW_ZONES, [(236, box(X0, Y0, X0 + 1000, Y0 + 1000))])
    log = stage_dir / "reads.log"
    r = run(["python", "-m", "pipeline.zones"], cwd=stage_dir, check=False,
            extra_env={**audit_env(REPO, log), "PYTHONPATH": f"{REPO / 'tests' / 'audit'}:{REPO}"})
    assert r.returncode == 0, r.stderr
    reads = log.read_text()
    assert RAW_ZONES in reads and "manifest.json" not in reads
    # the fourth output, the network's distances (one zone: no pair)
    assert (stage_dir / "results/zones/distances.csv").read_text().split() == [",".join(DISTANCE_COLUMNS)]
