"""User-facing errors.

A :class:`UserError` is raised for bad input: a file that is missing,
truncated or of the wrong kind, a missing column, a filter that leaves no rows,
invalid parameters. Its message names the file, column, step or key and says
what was expected. :func:`run_main` turns it into one line on stderr and exit
status 2. An ``OSError`` that names a file (a folder that cannot be written,
a full disk) is the machine's problem, not a bug, and gets one line too;
anything else is a bug and keeps its traceback.

:func:`run_main` also holds the *stage lock* (``.stage.lock`` in the working
directory, an exclusive ``flock``) while the stage runs: when ``dvc`` is
killed, the stage it started runs on as an orphan, and a second run in the
same workspace must not write the same outputs at the same time. The lock is
released by the kernel when its holder exits, however it exits.

SIGTERM unwinds a stage as Ctrl-C does (:class:`Terminated`), so that its cleanup runs, and ends it with
one line and exit status 143.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

LOCK_FILE = Path(".stage.lock")


class UserError(Exception):
    """Bad input or parameters, explained for the user."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the stage's main thread (:func:`run_main`). Python's default for SIGTERM ends the
    process on the spot, so no ``finally`` ran: temporaries stayed behind and a local Ray was left to reap
    itself. As an exception it unwinds like Ctrl-C: :func:`common.outputs.atomic_outputs` removes its
    temporaries and keeps the previous outputs, Ray is shut down, and a training run's checkpoint stays for
    the rerun to resume from. A KeyboardInterrupt because that is what Ray's driver lets through while it
    waits for tasks (it raises a KeyboardInterrupt of its own in place of any such), hence the flag."""


_terminated = False


def _raise_terminated(signum, frame) -> None:
    global _terminated
    _terminated = True
    raise Terminated


@contextlib.contextmanager
def stage_lock(name: str, path: Path = LOCK_FILE) -> Iterator[None]:
    """Hold the workspace's stage lock, or fail at once naming the stage that holds it and since when."""
    try:
        f = open(path, "a+")  # noqa: SIM115 (held for the stage's life)
    except OSError as exc:
        if not os.access(path.parent, os.W_OK):
            yield  # a read-only workspace: nothing can be written, and prepare_outputs will say so
            return
        raise UserError(f"{path}: cannot open the stage lock ({exc.strerror or exc}); expected a file this "
                        "user can write (remove what is there and rerun)") from None
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise UserError(f"{path}: {holder} holds this workspace's stage lock; wait for it to end or stop "
                            "that process (a dvc that was killed leaves its stage running), then rerun") from None
        f.truncate(0)
        f.write(f"stage {name} (pid {os.getpid()}, since {time.strftime('%Y-%m-%d %H:%M:%S %Z')})\n")
        f.flush()
        yield


def _stage_name() -> str:
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return spec.name if spec is not None else Path(sys.argv[0]).stem


def _asks_for_help(argv: list[str]) -> bool:
    return any(a in ("-h", "--help") for a in argv)


def run_main(main: Callable[[], object], lock: bool = True) -> None:
    """Run a stage's ``main`` under the stage lock (a command that writes nothing: ``lock=False``; a
    command asked for its ``--help`` takes no lock either); map :class:`UserError` to exit status 2, and
    SIGTERM (:class:`Terminated`) to one line and status 143."""
    lock = lock and not _asks_for_help(sys.argv[1:])
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        try:
            with stage_lock(_stage_name()) if lock else contextlib.nullcontext():
                main()
        except BaseException:
            # Whatever the unwinding raised: a library interrupted mid-way may turn the interrupt into an
            # error of its own (numba's compiler, caching a kernel, raises a RuntimeError).
            if _terminated:
                print(f"error: {_stage_name()}: stopped by SIGTERM before it finished; rerun it (outputs are "
                      "replaced only as a whole set, and a training run resumes from its last checkpoint)",
                      file=sys.stderr)
                sys.exit(128 + signal.SIGTERM)
            raise
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    except OSError as exc:
        if exc.filename is None:
            raise
        print(f"error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
