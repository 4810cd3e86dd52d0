"""The one helper for "the repository's params.yaml with these keys changed", in every form a test needs.

Keys are dotted (``"sim.neighbors"``) in a mapping, or given as keywords with ``__`` for the dots
(``sim__neighbors=3``). The repository's file is the base, so a test runs the values a run uses.
"""

from __future__ import annotations

import copy
from pathlib import Path

import yaml

from tests.helpers import REPO

BASE: dict = yaml.safe_load((REPO / "params.yaml").read_text())


def _changes(changes: dict | None, kw: dict) -> dict:
    return {**(changes or {}), **{k.replace("__", "."): v for k, v in kw.items()}}


def raw(changes: dict | None = None, **kw) -> dict:
    """A deep copy of the repository's params with the dotted keys set (a key may be new)."""
    out = copy.deepcopy(BASE)
    for dotted, value in _changes(changes, kw).items():
        node = out
        *parents, last = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[last] = value
    return out


def write(path: Path, changes: dict | None = None, **kw) -> Path:
    """Write the changed params to ``path`` (a file, or a folder to hold ``params.yaml``); return the file."""
    path = Path(path)
    if path.is_dir():
        path = path / "params.yaml"
    path.write_text(yaml.safe_dump(raw(changes, **kw), sort_keys=False))
    return path


def view(model, changes: dict | None = None, **kw):
    """A stage's view (or the whole file's schema, ``config.Params``) of the changed params, validated."""
    from common.params import validate

    return validate(model, raw(changes, **kw))


def sim(**changes):
    """The ``sim`` section with keys changed (``neighbors=3``)."""
    from sim.schema import SimParams

    return SimParams.model_validate({**BASE["sim"], **changes})


def policy_config(models_dir: str = "models", seed: int | None = None, **sim_changes):
    """What a policy is built with: the ``sim`` section with keys changed."""
    from sim.policies import PolicyConfig

    return PolicyConfig(sim=sim(**sim_changes), models_dir=str(models_dir), seed=seed)


def section(name: str, **changes):
    """One section of the params with keys changed, validated by its schema (e.g. ``section("clean")``)."""
    import config

    return getattr(config.Params, "model_fields")[name].annotation.model_validate({**BASE[name], **changes})
