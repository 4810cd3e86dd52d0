"""The ridehailing simulator (paper Section 3), its policies, Gymnasium env and evaluation stage.

Importing :mod:`sim` is cheap (the data stages import :mod:`sim.schema` through
:mod:`config`): it only points numba's on-disk cache at the right directory.
The Gymnasium environment ``sim/Rebalance-v0`` is registered by :mod:`sim.env`.

Numba's on-disk cache (``cache=True``) only notices edits to the file that
defines a function, not to the kernels it calls in other files, so a stale
kernel could survive an edit of, say, a policy. We therefore keep the cache in
a directory named after the sizes and modification times of the sources in
``sim/`` (under ``sim/__pycache__``, which git ignores), unless
``NUMBA_CACHE_DIR`` is set: any edit there starts a fresh cache. Only file
metadata is read, not contents, so importing :mod:`sim` reads no file a stage
does not declare. numba reads the variable when it is first imported; if it
already was, its config is updated instead.

Copies of the project (the tests' throw-away workspaces, a copy made for an
experiment) each compile the kernels afresh (about a minute), because numba keys
its cache by each source file's absolute path. With ``RIDEHAIL_NUMBA_CACHE`` set to
a directory, the cache is ``<dir>/numba-<hash>`` instead, the same hash of sizes
and modification times (so copies that keep modification times share it:
``cp -p``, ``rsync -a``, ``shutil.copy2``; a fresh checkout does not), and files are
keyed by their path inside the project
(:class:`sim.numba_cache.ProjectRelativeLocator`): copies with the same sources
share one compiled set. Other hashes' directories are left in place there (another
copy may be using them).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path


SHARED_CACHE_ENV = "RIDEHAIL_NUMBA_CACHE"  # a directory shared by copies of the project (see above)
_LOCATOR = "sim.numba_cache.ProjectRelativeLocator"


def _configure_numba_cache() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        st = path.stat()
        h.update(f"{path.relative_to(root)}:{st.st_size}:{st.st_mtime_ns};".encode())
    shared = os.environ.get(SHARED_CACHE_ENV)
    base = Path(shared) if shared else root / "__pycache__"
    cache = base / f"numba-{h.hexdigest()[:16]}"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        for old in () if shared else base.glob("numba-*"):
            if old != cache:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:  # read-only checkout: compile without a cache
        return
    settings = {"CACHE_DIR": str(cache), **({"CACHE_LOCATOR_CLASSES": _LOCATOR} if shared else {})}
    numba = sys.modules.get("numba")
    for key, value in settings.items():
        if numba is not None:
            setattr(numba.config, key, value)
        else:
            os.environ[f"NUMBA_{key}"] = value


_configure_numba_cache()
