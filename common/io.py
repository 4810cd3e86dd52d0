"""Deterministic output files, and reading them back with errors that name the file.

Stages write every output through :func:`atomic_outputs` (in
:mod:`common.outputs`, re-exported here), which replaces a stage's outputs
as one unit.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.outputs import atomic_outputs, prepare_outputs  # noqa: F401  (the stages' one import)


def _json_default(obj: object) -> object:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps_json(obj: object) -> str:
    """Deterministic JSON text (insertion order kept, no NaN)."""
    return json.dumps(obj, indent=2, default=_json_default, allow_nan=False) + "\n"


def metric(x: float) -> float:
    """A figure as the metrics files hold it: a float rounded to 6 decimals (their one precision)."""
    return float(round(float(x), 6))


def write_json(path: str | Path, obj: object) -> None:
    Path(path).write_text(dumps_json(obj))


def read_json(path: str | Path) -> object:
    """Parse a JSON file; a missing or malformed file is a UserError naming it."""
    from common.errors import UserError

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: file not found (run the stage that writes it first)") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid JSON: {exc}") from None


def read_table(path: str | Path, columns: Sequence[str] = (), **kw):
    """A parquet or CSV table (by its suffix) another stage wrote, as a polars DataFrame; a missing,
    truncated or malformed file, or one without ``columns``, is a UserError naming it."""
    import polars as pl

    from common.errors import UserError

    path = Path(path)
    try:
        df = pl.read_parquet(path, **kw) if path.suffix == ".parquet" else pl.read_csv(path, **kw)
    except FileNotFoundError:
        raise UserError(f"{path}: not found (run the stage that writes it first)") from None
    except (pl.exceptions.PolarsError, OSError, ValueError) as exc:
        raise UserError(f"{path}: not a readable table ({' '.join(str(exc).split())[:200]}); rerun the stage "
                        "that writes it") from None
    if missing := [c for c in columns if c not in df.columns]:
        raise UserError(f"{path}: missing column(s) {', '.join(missing)}")
    return df


def read_json_keys(path: str | Path, keys: Sequence[str]) -> dict:
    """A JSON object with at least ``keys``; otherwise a UserError naming the file and what is missing."""
    from common.errors import UserError

    obj = read_json(path)
    if not isinstance(obj, dict):
        raise UserError(f"{path}: expected a JSON object with keys {', '.join(keys)}")
    if missing := [k for k in keys if k not in obj]:
        raise UserError(f"{path}: missing key(s) {', '.join(missing)}")
    return obj


def write_matrix_csv(path: str | Path, ids: Sequence[int], matrix: np.ndarray, fmt: str = "{:.6g}") -> None:
    """Write a square matrix with zone IDs as header and first column.

    Non-finite entries are written as empty fields (``inf`` as ``inf``).
    """
    matrix = np.asarray(matrix)
    lines = ["origin," + ",".join(str(i) for i in ids)]
    for i, row in zip(ids, matrix):
        cells = []
        for x in row:
            if np.isnan(x):
                cells.append("")
            elif np.isinf(x):
                cells.append("inf" if x > 0 else "-inf")
            else:
                cells.append(fmt.format(x))
        lines.append(f"{i}," + ",".join(cells))
    Path(path).write_text("\n".join(lines) + "\n")


def read_matrix_csv(path: str | Path) -> tuple[list[int], np.ndarray]:
    """Read a matrix written by :func:`write_matrix_csv` (empty fields are NaN)."""
    from common.errors import UserError

    path = Path(path)
    try:
        lines = path.read_text().strip().splitlines()
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    if len(lines) < 2:
        raise UserError(f"{path}: expected a header and at least one row")
    header = lines[0].split(",")
    try:
        ids = [int(x) for x in header[1:]]
    except ValueError:
        raise UserError(f"{path}: header must be 'origin' then integer zone IDs, got {lines[0]!r}") from None
    rows = []
    for k, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        if len(cells) != len(ids) + 1:
            raise UserError(f"{path}: line {k} has {len(cells) - 1} values, expected {len(ids)}")
        try:
            if int(cells[0]) != ids[k - 2]:
                raise UserError(f"{path}: line {k} is origin {cells[0]}, expected {ids[k - 2]}")
            rows.append([float(c) if c else np.nan for c in cells[1:]])
        except ValueError:
            raise UserError(f"{path}: line {k} has a value that is not a number") from None
    if len(rows) != len(ids):
        raise UserError(f"{path}: {len(rows)} rows for {len(ids)} columns; expected a square matrix")
    return ids, np.array(rows, dtype=float)


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
