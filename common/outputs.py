"""Replacing a stage's outputs as one unit, and checking first that it can be done.

A stage writes all of its outputs through :func:`atomic_outputs`. Every
output gets a temporary sibling (``dir/.stem.tmp<PID>suffix``), or a temporary
in a scratch folder of the stage's own on the same file system (training, whose
temporaries live for minutes); only when the whole block has succeeded are they
moved into place, so a stage that fails leaves the previous outputs untouched.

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
import errno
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


# Linux's FS_IOC_GETFLAGS and the attributes under which a file can be neither renamed nor replaced
# (chattr +i, chattr +a): linux/fs.h.
_FS_IOC_GETFLAGS = 0x80086601
_FS_IMMUTABLE_FL, _FS_APPEND_FL = 0x10, 0x20


def _locked(path: Path) -> bool:
    """Whether ``path`` is immutable or append-only: no permission bit shows it, and even root's rename of
    it, or onto it, fails. False where the file system keeps no such attributes."""
    import array
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | (os.O_DIRECTORY if path.is_dir() else 0))
    except OSError:
        return False
    try:
        flags = array.array("i", [0, 0])
        fcntl.ioctl(fd, _FS_IOC_GETFLAGS, flags, True)
        return bool(flags[0] & (_FS_IMMUTABLE_FL | _FS_APPEND_FL))
    except OSError:
        return False
    finally:
        os.close(fd)


def check_replaceable(targets: list[Path]) -> None:
    """Refuse, before anything changes, a set in which an existing output cannot be replaced."""
    for target in targets:
        if (target.exists() or target.is_symlink()) and _locked(target):
            raise UserError(f"{target}: this output cannot be replaced (it is marked immutable or append-only: "
                            "see lsattr; chattr -i or -a clears it); nothing was changed")


def _replace_set(pairs: list[tuple[Path, Path]]) -> None:
    """Move every temporary onto its target, the old targets aside until all are in place; if one cannot
    be moved, put the old set back and say which output failed."""
    moved: list[tuple[Path, Path | None]] = []  # (target, where its old version waits, or None)
    try:
        for tmp, target in pairs:
            old = None
            if target.exists() or target.is_symlink():
                old = temp_sibling(target, "old")
                _remove(old)
                os.replace(target, old)
            moved.append((target, old))
            os.replace(tmp, target)
    except OSError as exc:
        failed = target
        for done, old in reversed(moved):  # what stands at a moved target now is always the new version
            if done.exists() or done.is_symlink():
                _remove(done)
            if old is not None and (old.exists() or old.is_symlink()):
                os.replace(old, done)
        for tmp, _ in pairs:
            _remove(tmp)
        raise UserError(f"{failed}: could not be replaced ({exc.strerror or exc}); the previous outputs are "
                        "kept, all of them") from None
    for _, old in moved:
        if old is not None:
            _remove(old)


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
    check_replaceable(targets)


def _write_journal(journal: Path, pairs: list[tuple[Path, Path]]) -> None:
    tmp = temp_sibling(journal)
    with open(tmp, "w") as f:
        json.dump({"pairs": [[str(a), str(b)] for a, b in pairs]}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, journal)


def check_complete(*paths: str | Path) -> None:
    """For a reader of another stage's output set: refuse a set whose replacement was interrupted (its
    journal is still there), which may hold new and old files side by side."""
    journal = journal_path([Path(p) for p in paths])
    if journal.exists():
        raise UserError(f"{journal}: the outputs beside it are half replaced (an interrupted run of the stage "
                        "that writes them); rerun that stage (dvc repro) before reading them")


def move_into(src: Path, tmp: Path) -> None:
    """Move a finished folder ``src`` onto the temporary path ``tmp`` that :func:`atomic_outputs` yielded,
    so that it is swapped in with the rest of the set."""
    _remove(tmp)
    os.replace(src, tmp)


def _temporaries(targets: list[Path], scratch: Path | None) -> list[Path]:
    """The temporary paths of ``targets``: siblings, or in ``scratch`` where it is on the same file system
    as every target (a rename cannot cross file systems)."""
    for target in targets:
        target.parent.mkdir(parents=True, exist_ok=True)
    if scratch is not None:
        scratch.mkdir(parents=True, exist_ok=True)
        _remove_stale_temps(scratch)
        if all(os.stat(scratch).st_dev == os.stat(t.parent).st_dev for t in targets):
            return [scratch / f".{t.stem}.{i}.tmp{os.getpid()}{t.suffix}" for i, t in enumerate(targets)]
    return [temp_sibling(t) for t in targets]


def _being_written(temps: list[Path], targets: list[Path]) -> Path:
    """The output whose temporary (or a file in it, for a folder) was written last: the one a write that
    failed was filling, as a stage writes its outputs one after the other."""
    newest, when = targets[0], -1
    for tmp, target in zip(temps, targets):
        files = [tmp] if not tmp.is_dir() else [p for p in tmp.rglob("*") if p.is_file()]
        for f in files:
            try:
                t = f.stat().st_mtime_ns
            except OSError:
                continue
            if t > when:  # ties (a coarse clock) go to the earlier output
                newest = target if f == tmp else target / f.relative_to(tmp)
                when = t
    return newest


@contextlib.contextmanager
def atomic_outputs(*paths: str | Path, scratch: Path | None = None) -> Iterator[list[Path]]:
    """Yield temporary paths for ``paths``; move them all into place, as one unit, on success.

    A temporary path may be written as a file or created as a directory.
    On an exception every temporary path is removed and the targets are left
    untouched. ``scratch``: a folder for the temporaries instead of the targets' own (outside a DVC
    output, so that a run killed while it writes leaves that output as it was).
    """
    targets = [Path(p) for p in paths]
    prepare_outputs(*targets)
    temps = _temporaries(targets, scratch)
    for tmp in temps:
        _remove(tmp)
    try:
        yield temps
    except BaseException as exc:
        full = isinstance(exc, OSError) and exc.errno == errno.ENOSPC
        writing = _being_written(temps, targets) if full else None
        for tmp in temps:
            _remove(tmp)
        if full:  # a write() names no file: say which
            raise UserError(f"{writing}: no space left on the device while writing it (one of "
                            f"{', '.join(str(t) for t in targets)}); the previous outputs are kept (free some "
                            "space and rerun)") from None
        raise
    missing = [str(t) for t, tmp in zip(targets, temps) if not tmp.exists()]
    if missing:
        for tmp in temps:
            _remove(tmp)
        raise RuntimeError(f"stage did not write its outputs: {', '.join(missing)}")
    journal = journal_path(targets)
    pairs = list(zip(temps, targets))
    try:
        check_replaceable(targets)  # again: minutes of work may lie between the stage's start and here
    except UserError:
        for tmp in temps:
            _remove(tmp)
        raise
    if len(pairs) > 1:
        try:
            _write_journal(journal, pairs)
        except OSError as exc:
            for tmp in [*temps, temp_sibling(journal)]:
                _remove(tmp)
            if exc.errno != errno.ENOSPC:
                raise
            raise UserError(f"{journal}: no space left on the device while writing it (the journal of the "
                            "replacement); the previous outputs are kept (free some space and rerun)") from None
    try:
        _replace_set(pairs)
    except UserError:  # the old set is back: nothing for a next run to complete
        if len(pairs) > 1:
            journal.unlink(missing_ok=True)
        raise
    # Only now: interrupted (Ctrl-C) between two renames, the journal stays for the next run to complete.
    if len(pairs) > 1:
        journal.unlink()
