"""The mechanics every params section shares: strict sections, strict YAML, one-line errors.

Each package owns the schemas of its own sections (``pipeline/schema.py``,
``sim/schema.py``, ``reports/schema.py``) and, for each of its stages, a *view*
(:class:`StageParams`): the sections that stage reads, validated strictly, with
the checks across them it needs. A stage loads its view with :func:`load` and
nothing else, so it depends on its own package's schema and this module only.
``python -m config`` composes every section into the schema of the whole file.

The schemas hold no default values: every value a run uses is written once, in
``params.yaml``. This module imports nothing first-party but :mod:`common.errors`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from common.errors import UserError

PARAMS_FILE = Path("params.yaml")

# Every float of a params file is finite: an infinity or NaN would pass a bound and fail late.
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
PosInt = Annotated[int, Field(gt=0)]
#: A seed: numpy's SeedSequence takes any integer, torch's manual_seed one below 2**64.
Seed = Annotated[int, Field(ge=0, lt=2**63)]

M = TypeVar("M", bound=BaseModel)


class Section(BaseModel):
    """A params section: unknown keys and silent type coercion are errors."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class StageParams(BaseModel):
    """One stage's view of ``params.yaml``: the top-level keys and sections it reads, each validated
    as strictly as a :class:`Section`. The file's other sections are not this stage's to check
    (``python -m config`` checks the whole file)."""

    model_config = ConfigDict(extra="ignore", strict=True, frozen=True)


def ordered_pair(v: list) -> list:
    if len(v) != 2 or v[0] > v[1]:
        raise ValueError(f"expected [low, high] with low <= high, got {v}")
    return v


#: Parts of an error's location that name a branch of a union type (``int | "all"``), not a key.
_UNION_TAGS = frozenset({"int", "float", "str", "bool", "list", "dict", "none"})


def _key(loc: tuple) -> str:
    parts = [str(p) for p in loc]
    return ".".join(p for p in parts if p not in _UNION_TAGS and not any(c in p for c in "[]-'"))


def format_errors(exc: ValidationError, path: Path) -> str:
    """One line: every problem, each naming its key (a message of several lines would be cut by tools).

    A value that fits no branch of a union (``fit.top_zones``: a number or "all") is one problem,
    its branches' messages joined by "or"."""
    problems: dict[str, list[str]] = {}
    for err in exc.errors():
        key = _key(err["loc"])
        if err["type"] == "extra_forbidden":
            problems.setdefault(f"unknown key '{key}'", [])
        elif err["type"] == "missing":
            problems.setdefault(f"missing key '{key}'", [])
        else:
            msg = err["msg"].removeprefix("Value error, ")
            # A validator may quote the value itself; a check across keys gets their whole section as
            # input, which is no value to quote (its message names the keys).
            quoted = "got" in msg or isinstance(err.get("input"), dict)
            got = "" if quoted else f" (got {err.get('input')!r})"
            problems.setdefault(f"'{key}'" if key else "", []).append(f"{msg}{got}")
    return f"{path}: invalid parameters: " + "; ".join(
        (f"{head}: {' or '.join(msgs)}" if head else " or ".join(msgs)) if msgs else head
        for head, msgs in problems.items())


def validate(model: type[M], raw: object, path: Path = PARAMS_FILE) -> M:
    """Validate an already-parsed mapping against ``model``; errors name the key."""
    if not isinstance(raw, dict):
        raise UserError(f"{path}: expected a mapping of sections at the top level")
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise UserError(format_errors(exc, path)) from None


class StrictLoader(yaml.SafeLoader):
    """YAML's safe loader, less two traps for a params file.

    A key given twice in one mapping is an error (plain YAML keeps the last one
    silently), and dates stay text (an unquoted ``2019-02-30`` would otherwise
    fail inside the YAML library), so the schema's own check reports them.
    """


def _mapping_without_duplicates(loader: StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep)


StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping_without_duplicates)
StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:timestamp"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}


def mixed_keys(raw: object, key: str = "") -> str | None:
    """The first mapping of ``raw`` (by its dotted key) whose keys mix numbers and text, else None.

    DVC sorts a mapping's keys when it writes dvc.lock, and numbers beside text make it fail
    after the stage has run; a params file must write such keys all quoted.
    """
    if not isinstance(raw, dict):
        return None
    if len({isinstance(k, str) for k in raw}) > 1:
        return key
    return next((found for k, v in raw.items() if (found := mixed_keys(v, f"{key}.{k}" if key else str(k)))), None)


def read_params(path: str | Path = PARAMS_FILE) -> dict:
    """The parsed params file, checked for what YAML alone accepts and DVC or the schemas cannot use."""
    path = Path(path)
    raw = read_yaml(path)
    if not isinstance(raw, dict):
        raise UserError(f"{path}: expected a mapping of sections at the top level")
    if key := mixed_keys(raw):
        raise UserError(f"{path}: invalid parameters: '{key}': mixes number and text keys, which DVC cannot "
                        'sort when it writes dvc.lock; quote every key ("1000", "1.25x", "default")')
    return raw


def load(view: type[M], path: str | Path = PARAMS_FILE) -> M:
    """Read the params file and validate ``view`` (a stage's :class:`StageParams`, or the whole file's)."""
    return validate(view, read_params(path), Path(path))


def read_yaml(path: str | Path) -> object:
    """Parse a params file; a missing file or bad YAML is a one-line :class:`UserError` naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserError(f"{path}: parameters file not found (run from the repository root)") from None
    try:
        return yaml.load(text, Loader=StrictLoader)  # noqa: S506 (StrictLoader is a SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        raise UserError(f"{path}: {where}not valid YAML: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise UserError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None
