"""Shared test helpers: where the optional real-data fixtures live, and skip markers."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from common.paths import PAPER_DIR

__all__ = ["CHROMIUM", "PAPER_DIR", "REAL_DIR", "REPO", "SHARED", "make_immutable", "requires_chromium",
           "requires_real"]

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL_DIR = SHARED / "data" / "real"

requires_real = pytest.mark.skipif(
    not REAL_DIR.is_dir(), reason=f"real TLC fixtures not present at {REAL_DIR} (fresh clone without ../shared)"
)

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
requires_chromium = pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed (apt install chromium)")


def stage_error(main, capsys) -> str:
    """Run a stage's ``main`` as its command does (``run_main``); return its one-line error (exit status 2)."""
    from common.errors import run_main

    with pytest.raises(SystemExit) as ei:
        run_main(main)
    assert ei.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


def make_immutable(path: Path, on: bool) -> bool:
    """Make ``path`` unwritable even for root (chattr +i), or by mode bits for other users; undo it with
    ``on=False``. False where chattr fails (no such tool, or a file system without the attribute)."""
    import os
    import subprocess

    if os.geteuid() != 0:
        path.chmod(0o555 if on else 0o755)
        return True
    return subprocess.run(["chattr", "+i" if on else "-i", str(path)], capture_output=True).returncode == 0
