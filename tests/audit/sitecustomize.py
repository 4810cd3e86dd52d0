"""Records the files each pipeline stage reads, for the DVC deps test (tests/test_structure.py).

Put this directory on PYTHONPATH and set ``RIDEHAIL_AUDIT_LOG`` to a file: every
Python process started as ``python -m MODULE`` (and the processes it spawns,
which inherit ``RIDEHAIL_AUDIT_STAGE``) appends ``MODULE<TAB>path`` for each file
it opens for reading, through an audit hook (PEP 578), imports included.
"""

import os
import sys


def _install() -> None:
    log = os.environ.get("RIDEHAIL_AUDIT_LOG")
    if not log:
        return
    argv = list(getattr(sys, "orig_argv", []))
    stage = os.environ.get("RIDEHAIL_AUDIT_STAGE")
    if "-m" in argv[:-1]:
        stage = argv[argv.index("-m") + 1]
        os.environ["RIDEHAIL_AUDIT_STAGE"] = stage
    if not stage:
        return
    out = open(log, "a", buffering=1)  # noqa: SIM115 (kept open for the process's life)
    writes = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
    seen = set()

    def hook(event, args):
        if event != "open":
            return
        path, mode, flags = args
        if not isinstance(path, str):
            return
        if mode is not None and any(c in mode for c in "wax+"):
            return
        if mode is None and isinstance(flags, int) and flags & writes:
            return
        if mode is None and not os.path.isabs(path) and not os.path.exists(path):
            return  # os.open relative to a dir_fd (shutil.rmtree walking a folder it deletes), not a read
        full = os.path.abspath(path)
        if full not in seen:
            seen.add(full)
            out.write(f"{stage}\t{full}\n")

    sys.addaudithook(hook)


_install()
