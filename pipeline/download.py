"""Stage ``download``: put the month(s) of trips and the taxi zones in ``data/raw/``.

``data.source`` in params.yaml picks where they come from; every source writes
the same four files, so later stages cannot tell them apart:

* ``trips.parquet``        one month of yellow-taxi trips (TLC schema)
* ``taxi_zones.zip``       the taxi-zone shapefile, zipped
* ``taxi_zone_lookup.csv`` LocationID, Borough, Zone, service_zone
* ``manifest.json``        source, month, and name/bytes/sha256/origin of each file

The month is ``data.year``/``data.month``, or each month of ``data.months``: with several,
``trips.parquet`` is a directory of one file per month (``trips.parquet/2019-10.parquet``, ...;
:func:`pipeline.tlc.trips_names`) and the manifest lists them (``months``; its ``year`` and
``month`` are then the first month's). One month in ``data.months`` is the same run as
``data.year``/``data.month`` set to it, byte for byte.

The trips are those of ``data.service``: the yellow taxis (default), or the High Volume FHV records
(``fhvhv``: from ``data.urls.fhvhv_trips``, or local files in either of their layouts,
:mod:`pipeline.fhvhv`, checked here by their header); the manifest then records ``service``.

Sources:

* ``sample`` (default, offline): the sample city of :mod:`pipeline.samplecity`,
  seeded by the top-level ``seed``: ``data.sample_rows`` rows a month of yellow trips, or with
  ``data.service: fhvhv`` its High Volume FHV edition (:mod:`pipeline.samplecity.hvfhv`,
  ``data.sample_rows_fhvhv`` rows a month);
* ``tlc``: the TLC's published files, from the URL templates in ``data.urls``
  (see :mod:`pipeline.http` for retries and resume; partial downloads are kept
  in ``data/cache/`` so an interrupted run continues where it stopped);
* ``local``: files already on disk, named by ``data.local.*`` (``data.local.trips``: one
  file per month, a list for several); a ``.shp`` is zipped deterministically with its sidecars.

The whole directory is written through one :func:`~common.io.atomic_outputs`,
so a failure leaves the previous ``data/raw`` (or none) untouched. Identical
params and inputs give byte-identical outputs (the manifest holds no times).

Usage: ``python -m pipeline.download [--params PATH]`` from the repository root.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import zipfile
from pathlib import Path

from pipeline import fhvhv, http
from common.errors import UserError, run_main
from common.io import atomic_outputs, sha256_file, write_json
from common.params import PARAMS_FILE, load
from common.paths import CACHE_DIR, RAW_DIR, RAW_LOOKUP, RAW_MANIFEST, RAW_TRIPS, RAW_ZONES
from pipeline.samplecity import generate, generate_months
from pipeline.schema import DownloadView, month_label
from pipeline.tlc import SOURCE_KEYS, check_parquet, read_lookup, trips_names


TRIPS, ZONES, LOOKUP = RAW_TRIPS.name, RAW_ZONES.name, RAW_LOOKUP.name
# Shapefile parts worth shipping; .shp/.shx/.dbf are the mandatory ones.
SHAPE_PARTS = (".shp", ".shx", ".dbf", ".prj", ".cpg")
SHAPE_REQUIRED = (".shp", ".shx", ".dbf")
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # fixed member time: the zip must not depend on file mtimes
ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # local file header; end record of an empty zip


# ----------------------------------------------------------------------- checks
def _peek(path: Path, n: int = 40) -> bytes:
    with open(path, "rb") as f:
        return f.read(n)


def check_trips(path: Path, label: str) -> None:
    """``path`` must be a complete parquet file: ``PAR1`` at both ends and a readable footer."""
    check_parquet(path, "trips file", label)


def check_fhvhv_trips(path: Path, label: str) -> None:
    """A High Volume FHV month: a complete parquet file whose header is one of the two layouts, so that a
    wrong file stops here and not in clean."""
    check_trips(path, label)
    fhvhv.header(path, label)


def trips_check(params: DownloadView):
    """The check of the trips files of ``data.service``."""
    return check_fhvhv_trips if params.data.service == "fhvhv" else check_trips


def _shape_members(names: list[str]) -> dict[str, list[str]]:
    """Group zip member names by shapefile stem -> list of lower-case suffixes present."""
    stems: dict[str, list[str]] = {}
    for name in names:
        p = Path(name)
        stems.setdefault(str(p.with_suffix("")), []).append(p.suffix.lower())
    return stems


def check_zones_zip(path: Path, label: str) -> None:
    """``path`` must be a sound zip holding a shapefile (.shp with .shx and .dbf)."""
    if _peek(path, 4) not in ZIP_MAGIC:
        raise UserError(
            f"{label}: expected a zip of the taxi-zone shapefile, but it starts with {_peek(path)!r}"
        )
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise UserError(f"{label}: not a readable zip file: {exc}") from None
    if bad is not None:
        raise UserError(f"{label}: zip member {bad} is corrupt (CRC mismatch)")
    for stem, suffixes in _shape_members(names).items():
        if ".shp" in suffixes:
            missing = [s for s in SHAPE_REQUIRED if s not in suffixes]
            if missing:
                raise UserError(f"{label}: shapefile {stem}.shp in the zip lacks {', '.join(missing)}")
            return
    raise UserError(f"{label}: the zip holds no shapefile (.shp); members: {', '.join(names) or 'none'}")


def check_lookup(path: Path, label: str) -> None:
    """``path`` must be a CSV with LocationID, Borough, Zone, service_zone and integer LocationIDs."""
    read_lookup(path, label)


CHECKS = {TRIPS: check_trips, ZONES: check_zones_zip, LOOKUP: check_lookup}


def _check(name: str, path: Path, label: str, checks: dict = CHECKS) -> None:
    """The check of a data/raw file by its name (a month's ``trips.parquet/YYYY-MM.parquet`` is a trips file)."""
    checks[name.split("/")[0]](path, label)


def _file_entry(file: Path, name: str | None = None, **origin: object) -> dict:
    """Manifest entry of an output file (``name``: its path in data/raw, default its file name), plus
    where it came from (url, path, ...)."""
    return {"name": name or file.name, "bytes": file.stat().st_size, "sha256": sha256_file(file), **origin}


def _months(params: DownloadView) -> list[tuple[int, int]]:
    return params.data.month_list


# ----------------------------------------------------------------------- sample
def _relative(obj: object, tmp: Path, raw_dir: Path) -> object:
    """Replace the temporary output directory by the final one in the generator's facts.

    The temp directory's name contains the process id; leaving it in the
    manifest would make two identical runs differ.
    """
    if isinstance(obj, dict):
        return {k: _relative(v, tmp, raw_dir) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_relative(v, tmp, raw_dir) for v in obj]
    if isinstance(obj, (str, Path)):
        text = str(obj)
        for prefix in (str(tmp.resolve()), str(tmp)):
            if text == prefix or text.startswith(prefix + "/"):
                return str(raw_dir) + text[len(prefix):]
        return text if isinstance(obj, Path) else obj
    return obj


def from_sample(params: DownloadView, out: Path, raw_dir: Path) -> dict:
    """Generate the sample city into ``out`` (each month of ``data.months``); return the manifest entries."""
    d = params.data
    months = _months(params)
    rows = d.service_sample_rows
    # the yellow call as it always was: its facts and files are the default run's
    service = {} if d.service == "yellow" else {"service": d.service}
    if len(months) == 1:
        (year, month), = months
        facts = generate(out, rows=rows, seed=params.seed, year=year, month=month, **service)
    else:
        facts = generate_months(out, rows=rows, seed=params.seed, months=months, trips_dir=TRIPS, **service)
    files = []
    checks = {**CHECKS, TRIPS: trips_check(params)}
    for name in (*trips_names(months), ZONES, LOOKUP):
        path = out / name
        label = f"pipeline.samplecity output {name}"
        if not path.is_file():
            raise UserError(f"{label}: the generator did not write it")
        _check(name, path, label, checks)
        files.append(_file_entry(path, name, generator="pipeline.samplecity"))
    return {"seed": params.seed, "rows": rows, "files": files,
            "generator": _relative(facts if facts is not None else {}, out, raw_dir)}


# -------------------------------------------------------------------------- tlc
def tlc_urls(params: DownloadView) -> dict[str, str]:
    """File name in data/raw -> URL: the trips of each month (``data.months``, or ``data.year``/``data.month``)
    from the ``data.urls.trips`` template, then the zones and the lookup."""
    u = params.data.urls
    months = _months(params)
    template = params.data.trips_template
    trips = {name: template.format(year=y, month=m) for name, (y, m) in zip(trips_names(months), months)}
    return {**trips, ZONES: u.zones, LOOKUP: u.lookup}


URL_PARAM = {name: f"data.urls.{key}" for name, key in SOURCE_KEYS.items()}  # as later stages' messages say


def from_tlc(params: DownloadView, out: Path, cache_dir: Path, **http_kw) -> dict:
    """Download the files (the trips of each month, the zones, the lookup) into ``out``; return the
    manifest entries."""
    settings = http.Settings.of(params.data.http)
    urls = tlc_urls(params)
    months = dict(zip(trips_names(_months(params)), _months(params)))
    param = "data.months" if params.data.months else "data.year/data.month"
    url_param = {**URL_PARAM, TRIPS: params.data.trips_url_param}
    checks = {**CHECKS, TRIPS: trips_check(params)}
    # Small files first: if one of them fails, the big trips files are not yet
    # downloaded and thrown away with the atomic output.
    for name in (LOOKUP, ZONES, *months):
        url = urls[name]
        key = name.split("/")[0]
        label = f"{url_param[key]} ({url})"
        try:
            http.download(url, out / name, cache_dir=cache_dir, settings=settings,
                          check=lambda p, key=key, label=label: checks[key](p, label), **http_kw)
        except http.NetworkUnreachable as exc:
            raise UserError(
                f"{exc}. data.source=tlc needs the internet; to run offline set data.source=sample "
                f"(the built-in sample city) or data.source=local (with data.local.trips/zones/lookup) "
                f"in params.yaml"
            ) from None
        except http.HttpStatusError as exc:
            hint = ""
            if exc.status == 404 and name in months:
                hint = f" (is {month_label(*months[name])} published? check {param})"
            raise UserError(f"{url_param[key]}: {exc}{hint}") from None
    return {"files": [_file_entry(out / n, n, url=urls[n]) for n in (*months, ZONES, LOOKUP)]}


# ------------------------------------------------------------------------ local
def _local_path(value: str, param: str, what: str) -> Path:
    path = Path(value).expanduser()
    if not path.exists():
        raise UserError(f"{param}: {what} not found: {path}")
    if not path.is_file():
        kind = "a directory" if path.is_dir() else "a device, pipe or socket, not a regular file"
        raise UserError(f"{param}: expected a file ({what}), got {kind}: {path}")
    return path


def _sidecars(shp: Path, param: str) -> dict[str, Path]:
    """The shapefile's parts beside ``shp``, by lower-case suffix (any case on disk)."""
    found = {p.suffix.lower(): p for p in shp.parent.iterdir()
             if p.is_file() and p.stem == shp.stem and p.suffix.lower() in SHAPE_PARTS}
    missing = [s for s in SHAPE_REQUIRED if s not in found]
    if missing:
        lacks = ", ".join(shp.stem + s for s in missing)
        raise UserError(f"{param}: shapefile {shp} lacks {lacks} beside it")
    return found


def zip_shapefile(shp: Path, dest: Path, param: str = "shapefile") -> list[str]:
    """Zip ``shp`` and its sidecars into ``dest`` deterministically; return the member names.

    Members are named ``taxi_zones.<ext>`` (like the TLC's zip), sorted, with a
    fixed time stamp and permissions, so the bytes depend on the contents only.
    """
    with open(shp, "rb") as f:
        head = f.read(4)
    if int.from_bytes(head, "big") != 9994:  # the shapefile main-file code
        raise UserError(f"{param}: {shp} is not a shapefile (.shp file code 9994 missing)")
    parts = _sidecars(shp, param)
    stem = Path(ZONES).stem
    members = sorted((stem + suffix, path) for suffix, path in parts.items())
    with zipfile.ZipFile(dest, "w") as zf:
        for name, path in members:
            info = zipfile.ZipInfo(name, date_time=ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3  # unix, whatever this machine is
            info.external_attr = 0o100644 << 16
            zf.writestr(info, path.read_bytes(), compresslevel=9)
    return [name for name, _ in members]


def from_local(params: DownloadView, out: Path) -> dict:
    """Validate and copy the files named in ``data.local``; return the manifest entries.

    ``data.local.trips`` is one file per month, in the order of ``data.months`` (the schema checks
    the count): one path, or a list.
    """
    loc = params.data.local
    listed = loc.trips if isinstance(loc.trips, list) else [loc.trips]
    names = trips_names(_months(params))
    trips = []
    for i, value in enumerate(listed):
        param = f"data.local.trips[{i}]" if isinstance(loc.trips, list) else "data.local.trips"
        path = _local_path(value, param, "trips parquet")
        trips_check(params)(path, f"{param} ({path})")
        trips.append(path)
    zones = _local_path(loc.zones, "data.local.zones", "zone shapefile or zip")
    lookup = _local_path(loc.lookup, "data.local.lookup", "zone lookup CSV")
    check_lookup(lookup, f"data.local.lookup ({lookup})")

    for name, path in zip(names, trips):
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, out / name)
    zone_entry: dict = {"path": loc.zones}
    if zones.suffix.lower() == ".shp":
        zone_entry["members"] = zip_shapefile(zones, out / ZONES, f"data.local.zones ({zones})")
    elif zones.suffix.lower() == ".zip":
        check_zones_zip(zones, f"data.local.zones ({zones})")
        shutil.copyfile(zones, out / ZONES)
    else:
        raise UserError(f"data.local.zones: expected a shapefile (.shp) or a zip of one, got {zones}")
    shutil.copyfile(lookup, out / LOOKUP)
    return {"files": [
        *(_file_entry(out / name, name, path=value) for name, value in zip(names, listed)),
        {**_file_entry(out / ZONES), **zone_entry},
        _file_entry(out / LOOKUP, path=loc.lookup),
    ]}


# ------------------------------------------------------------------------ stage
def run(params: DownloadView, *, raw_dir: Path = RAW_DIR, cache_dir: Path = CACHE_DIR, **http_kw) -> dict:
    """Write ``raw_dir`` from ``data.source``; return the manifest.

    ``http_kw`` goes to :func:`pipeline.http.download` (tests pass ``sleep``).
    """
    d = params.data
    months = _months(params)
    with atomic_outputs(raw_dir) as (tmp,):
        tmp.mkdir()
        (year, month) = months[0]
        head = {"source": d.source, "year": year, "month": month}
        if d.service != "yellow":  # absent for yellow: the default run's manifest is the one it always was
            head["service"] = d.service
        if len(months) > 1:
            head["months"] = [month_label(y, m) for y, m in months]
        if d.source == "sample":
            body = from_sample(params, tmp, raw_dir)
        elif d.source == "tlc":
            body = from_tlc(params, tmp, cache_dir, **http_kw)
        else:
            body = from_local(params, tmp)
        manifest = {**head, **body}
        write_json(tmp / RAW_MANIFEST.name, manifest)
    return manifest


def _summary(manifest: dict, raw_dir: Path) -> str:
    sizes = ", ".join(f"{f['name']} {f['bytes'] / 2**20:.1f} MiB" for f in manifest["files"])
    months = manifest.get("months") or [month_label(manifest["year"], manifest["month"])]
    month = months[0] if len(months) == 1 else f"{months[0]} to {months[-1]} ({len(months)} months)"
    return f"download: wrote {raw_dir} from {manifest['source']} {month}: {sizes}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m pipeline.download", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", type=Path, default=PARAMS_FILE, help="parameters file (default: params.yaml)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    manifest = run(load(DownloadView, args.params))
    print(_summary(manifest, RAW_DIR), file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
