"""A throw-away copy of the project for end-to-end runs of the DVC pipeline.

The copy holds the working tree's tracked and untracked (not ignored) files, so
tests exercise the code as it is now, committed or not, in a fresh git + DVC repo
with no cache, like a fresh clone.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from tests.helpers import REPO

VENV_BIN = Path(sys.executable).parent


def project_files() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, capture_output=True, check=True
    ).stdout.decode()
    return [f for f in out.split("\0") if f and (REPO / f).is_file()]


def set_dotted(params: dict, dotted: str, value) -> None:
    """Set ``params["a"]["b"] = value`` for ``dotted`` = "a.b"."""
    node = params
    *parents, last = dotted.split(".")
    for key in parents:
        node = node[key]
    node[last] = value


def make_workspace(dest: Path, params_changes: dict | None = None) -> Path:
    """Copy the project into ``dest``, make it a git repo, apply ``params_changes`` (dotted keys)."""
    for rel in project_files():
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, target)
    if params_changes:
        params = yaml.safe_load((dest / "params.yaml").read_text())
        for dotted, value in params_changes.items():
            set_dotted(params, dotted, value)
        (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = ["git", "-c", "user.name=test", "-c", "user.email=test@example.org"]
    subprocess.run(git + ["init", "-q"], cwd=dest, check=True)
    subprocess.run(git + ["add", "-A"], cwd=dest, check=True)
    subprocess.run(git + ["commit", "-qm", "workspace"], cwd=dest, check=True)
    return dest


def env(extra: dict | None = None) -> dict:
    """Environment in which ``python`` and ``dvc`` are this virtualenv's."""
    return {**os.environ, "PATH": f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}", "DVC_NO_ANALYTICS": "1",
            **(extra or {})}


def audit_env(root: Path, log: Path) -> dict:
    """Extra environment that makes every stage of ``root`` log the files it reads to ``log``."""
    return {"PYTHONPATH": str(root / "tests" / "audit"), "RIDEHAIL_AUDIT_LOG": str(log)}


def run(cmd: list[str], cwd: Path, check: bool = True, timeout: float = 1800,
        extra_env: dict | None = None) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, cwd=cwd, env=env(extra_env), capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}")
    return r


def dvc(*args: str, cwd: Path, check: bool = True, timeout: float = 1800,
        extra_env: dict | None = None) -> subprocess.CompletedProcess:
    return run([str(VENV_BIN / "dvc"), *args], cwd=cwd, check=check, timeout=timeout, extra_env=extra_env)
