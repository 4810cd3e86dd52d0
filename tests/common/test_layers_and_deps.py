"""The layout rules: layers that point one way, stages that depend on their own layer only, small files,
DVC deps that cover what each stage imports, and params views that are what dvc.yaml declares.

Read from the source (``tests/imports.py``), so they cost milliseconds. The end-to-end test checks the
same deps at run time, files read included (``tests/e2e/test_pipeline.py``).
"""

from __future__ import annotations

import ast
import importlib
import re
import subprocess
from pathlib import Path

import pytest
import yaml

from tests.helpers import REPO
from tests.imports import PACKAGES, closure, direct_imports, module_file

MAX_LINES = 700
STAGES = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]


def modules(package: str) -> list[str]:
    out = []
    for path in sorted((REPO / package).rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(".".join(parts))
    return out


def top(name: str) -> str:
    return name.split(".")[0]


ALLOWED = {  # package -> the first-party packages its modules may import
    "common": {"common"},
    "pipeline": {"common", "pipeline"},
    "sim": {"common", "sim"},
    "reports": {"common", "reports"},
    "config": {"common", "config", "pipeline", "sim", "reports"},  # the whole file's check, no stage's
}


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_layers_point_one_way(package):
    bad = [(m, i) for m in modules(package) for i in direct_imports(m) if top(i) not in ALLOWED[package]]
    assert not bad, f"{package} imports outside its layer: {bad}"


def test_schemas_see_only_the_bottom_layer():
    for schema in ("pipeline.schema", "sim.schema", "reports.schema"):
        assert {top(i) for i in direct_imports(schema)} <= {"common"}, schema


def stage_modules() -> dict[str, tuple[str, list[str]]]:
    out = {}
    for name, st in STAGES.items():
        cmd = st["cmd"].split()
        assert cmd[:2] == ["python", "-m"], f"stage {name}: expected 'python -m MODULE', got {st['cmd']!r}"
        out[name] = (cmd[2], [d for d in st.get("deps", [])])
    return out


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_each_stage_runs_and_depends_on_its_own_layer_only(stage):
    module, deps = stage_modules()[stage]
    own = top(module)
    ran = {top(m) for m in closure(module)}
    assert ran <= {"common", own}, f"stage {stage} runs {ran - {'common', own}}"
    listed = {d.split("/")[0] for d in deps if d.endswith(".py") or d.split("/")[0] in PACKAGES}
    assert listed <= {"common", own}, f"stage {stage} lists code of {listed - {'common', own}} in its deps"


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_stage_deps_cover_every_module_it_imports(stage):
    module, deps = stage_modules()[stage]
    assert module_file(module) is not None, f"stage {stage}: no module {module}"
    files = sorted(str(module_file(m).relative_to(REPO)) for m in closure(module))
    missing = [f for f in files if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps)]
    assert not missing, f"stage {stage} runs {missing} but its deps do not cover them"


def _view_of(module: str):
    """The params view a stage module loads (the one StageParams subclass its source passes to ``load``)."""
    src = module_file(module).read_text()
    names = set(re.findall(r"\bload\((\w+View)\b", src))
    assert len(names) == 1, f"{module}: expected one params view passed to load(), found {names}"
    mod = importlib.import_module(module)
    return getattr(mod, names.pop())


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_each_stage_reads_the_params_dvc_yaml_declares(stage):
    """The sections of a stage's params view are those its dvc.yaml params name (a section, or keys of it)."""
    view = _view_of(stage_modules()[stage][0])
    declared = {p.split(".")[0] for p in STAGES[stage].get("params", [])}
    assert set(view.model_fields) == declared, (stage, sorted(view.model_fields), sorted(declared))


def test_no_field_of_any_schema_has_a_default():
    """Every value a run uses is written once, in params.yaml: the schemas only check it."""
    import config

    def walk(model, path=""):
        for name, field in model.model_fields.items():
            assert field.is_required(), f"{path}{name} has a default ({field.default!r}); params.yaml holds it"
            ann = field.annotation
            if isinstance(ann, type) and hasattr(ann, "model_fields"):
                walk(ann, f"{path}{name}.")

    walk(config.Params)


def test_importing_sim_or_a_schema_does_nothing():
    """No side effects: sim/__init__.py is a docstring; the numba cache is set up by the kernel modules."""
    tree = ast.parse((REPO / "sim" / "__init__.py").read_text())
    assert all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in tree.body)
    assert "sim.jit" in direct_imports("sim.core") and "sim.jit" not in closure("sim.schema")


def test_the_runner_names_no_policy():
    assert {m for m in direct_imports("sim.runner") if m.startswith("sim.policies.")} <= {"sim.policies.base"}


def test_no_source_file_is_over_700_lines():
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "*.py"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.split()
    long = {f: n for f in files if (REPO / f).is_file() and (n := len((REPO / f).read_text().splitlines())) > MAX_LINES}
    assert not long, long


HISTORY = re.compile(r"this round|previous baseline|last session|before this round|issue [0-9]+", re.I)


def test_no_history_in_the_code_the_params_or_the_front_door():
    """Measurements and history go in commits and docs/, not in the code, params.yaml, dvc.yaml or the README."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    this = str(Path(__file__).resolve().relative_to(REPO))  # it holds the pattern
    checked = [f for f in files if (f.endswith(".py") and f != this) or f in ("params.yaml", "dvc.yaml", "README.md")]
    found = [f"{f}: {m.group(0)!r}" for f in checked if (REPO / f).is_file()
             for m in [HISTORY.search((REPO / f).read_text())] if m]
    assert not found, found


def test_every_first_party_package_is_known_to_the_import_walk():
    found = {p.parent.name for p in REPO.glob("*/__init__.py")} - {"tests", "benchmarks"}
    assert found <= set(PACKAGES), found - set(PACKAGES)
