"""The ridehailing simulator (paper Section 3), its policies, Gymnasium env and evaluation stage.

Importing :mod:`sim` registers the Gymnasium environment ``sim/Rebalance-v0``
(see :mod:`sim.env`); nothing is compiled until a kernel is first called.

Numba's on-disk cache (``cache=True``) only notices edits to the file that
defines a function, not to the kernels it calls in other files, so a stale
kernel could survive an edit of, say, a policy. We therefore keep the cache in
a directory named after a hash of the sources in ``sim/`` that use numba (under
``sim/__pycache__``, which git ignores), unless ``NUMBA_CACHE_DIR`` is set.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path


def _configure_numba_cache() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"numba" in text and path.name != "__init__.py":
            h.update(str(path.relative_to(root)).encode())
            h.update(text)
    base = root / "__pycache__"
    cache = base / f"numba-{h.hexdigest()[:16]}"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        for old in base.glob("numba-*"):
            if old != cache:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:  # read-only checkout: compile without a cache
        return
    import numba

    numba.config.CACHE_DIR = str(cache)


_configure_numba_cache()


def _register() -> None:
    import gymnasium

    if "sim/Rebalance-v0" not in gymnasium.registry:
        gymnasium.register(id="sim/Rebalance-v0", entry_point="sim.env:RebalanceEnv")


_register()
