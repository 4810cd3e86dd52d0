"""Replacing a stage's outputs as one unit, and checking first that it can be done.

A stage writes all of its outputs through :func:`atomic_outputs`. Every
output gets a temporary sibling (``dir/.stem.tmp<PID>suffix``); only when the
whole block has succeeded are they moved into place, so a stage that fails
leaves the previous outputs untouched.

Moving several files is several renames, and a kill can fall between two of
them. So before the first rename a *journal* listing every (temporary,
target) pair is written next to the first target (``dir/.stem.journal``,
itself renamed into place, so it exists whole or not at all). The next run of
the stage (:func:`prepare_outputs`, also called on entry of
:func:`atomic_outputs`) finds it and completes the renames it lists: the set
a reader sees is the old one or the new one, never a mix. Temporary files of
runs that were killed before their journal was written belong to no set; they
are removed when their process is gone.

Stages call :func:`prepare_outputs` at the start, after their params and
inputs are validated and before any long computation, so that an output
folder that cannot be written is reported in one line before minutes of work,
and nothing has been changed by then.

Under ``dvc repro`` every output is declared ``persist: true`` (see
``dvc.yaml``): DVC then leaves the previous outputs in place while the stage
runs, instead of deleting them first, and the replacement here is what
changes them.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from common.errors import UserError

_TEMP = re.compile(r"^\..*\.(?:tmp|old)(?P<pid>\d+)(?:\.[^.]*)?$")


def temp_sibling(path: Path, tag: str = "tmp") -> Path:
    # Keep the suffix: some writers pick the format from it (matplotlib, geopandas).
    return path.with_name(f".{path.stem}.{tag}{os.getpid()}{path.suffix}")


def journal_path(targets: list[Path]) -> Path:
    return targets[0].with_name(f".{targets[0].stem}.journal")


def _missing_ok(func, name, exc_info) -> None:
    """``shutil.rmtree``'s error handler: an entry that is already gone is not an error."""
    if not issubclass(exc_info[0], FileNotFoundError):
        raise exc_info[1]


def _remove(path: Path) -> None:
    """Delete a file or a folder tree. What another process deletes at the same time is not an error:
    two Ray tasks retried after their workers were killed may clear the same dead writer's temporary
    folder at once, and the slower one would find ``plots`` (a dvclive folder) gone and fail the stage."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, onerror=_missing_ok)
        else:
            path.unlink()
    except FileNotFoundError:
        pass


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _swap(tmp: Path, target: Path) -> None:
    """Move ``tmp`` onto ``target``; a directory target is moved aside first (a rename cannot replace one)."""
    if target.is_dir() and not target.is_symlink():
        old = temp_sibling(target, "old")
        _remove(old)
        os.replace(target, old)
        os.replace(tmp, target)
        shutil.rmtree(old)
    else:
        os.replace(tmp, target)


def _roll_forward(journal: Path) -> None:
    """Complete the renames of a journal left by a killed run (see the module docstring)."""
    try:
        pairs = json.loads(journal.read_text())["pairs"]
    except (OSError, ValueError, KeyError, TypeError):
        raise UserError(f"{journal}: unreadable journal of an interrupted output replacement; "
                        "delete it and rerun the stage") from None
    for tmp, target in pairs:
        tmp, target = Path(tmp), Path(target)
        if tmp.exists():
            _swap(tmp, target)
    journal.unlink()


def _remove_stale_temps(folder: Path) -> None:
    """Delete the temporary files (``.stem.tmp<PID>...``, ``.stem.old<PID>...``) of writers that have ended."""
    if not folder.is_dir():
        return
    for entry in folder.iterdir():
        m = _TEMP.match(entry.name)
        if m and not _alive(int(m["pid"])):
            _remove(entry)


def _check_writable(folder: Path) -> None:
    """Create and delete a probe file: permission bits alone say nothing for root or read-only mounts."""
    probe = folder
    while not probe.exists():  # the first existing ancestor must let us create the missing folders
        probe = probe.parent
    if not probe.is_dir():
        raise UserError(f"{folder}: cannot create the output folder, {probe} is a file")
    try:
        fd, name = tempfile.mkstemp(prefix=".probe", dir=probe)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise UserError(f"{probe}: output folder is not writable ({exc.strerror})") from None


def prepare_outputs(*paths: str | Path) -> None:
    """Before a stage changes anything: finish an interrupted replacement of these outputs,
    remove temporary files of killed runs, and check that every output folder can be written."""
    targets = [Path(p) for p in paths]
    journal = journal_path(targets)
    if journal.exists():
        _roll_forward(journal)
    for folder in dict.fromkeys(t.parent for t in targets):
        _check_writable(folder)
        _remove_stale_temps(folder)


def _write_journal(journal: Path, pairs: list[tuple[Path, Path]]) -> None:
    tmp = temp_sibling(journal)
    with open(tmp, "w") as f:
        json.dump({"pairs": [[str(a), str(b)] for a, b in pairs]}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, journal)


def move_into(src: Path, tmp: Path) -> None:
    """Move a finished folder ``src`` onto the temporary path ``tmp`` that :func:`atomic_outputs` yielded,
    so that it is swapped in with the rest of the set."""
    _remove(tmp)
    os.replace(src, tmp)


@contextlib.contextmanager
def atomic_outputs(*paths: str | Path) -> Iterator[list[Path]]:
    """Yield temporary paths for ``paths``; move them all into place, as one unit, on success.

    A temporary path may be written as a file or created as a directory.
    On an exception every temporary path is removed and the targets are left
    untouched.
    """
    targets = [Path(p) for p in paths]
    prepare_outputs(*targets)
    temps = [temp_sibling(p) for p in targets]
    for target, tmp in zip(targets, temps):
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove(tmp)
    try:
        yield temps
    except BaseException:
        for tmp in temps:
            _remove(tmp)
        raise
    missing = [str(t) for t, tmp in zip(targets, temps) if not tmp.exists()]
    if missing:
        for tmp in temps:
            _remove(tmp)
        raise RuntimeError(f"stage did not write its outputs: {', '.join(missing)}")
    journal = journal_path(targets)
    pairs = list(zip(temps, targets))
    if len(pairs) > 1:
        _write_journal(journal, pairs)
    for tmp, target in pairs:
        _swap(tmp, target)
    if len(pairs) > 1:
        journal.unlink()
