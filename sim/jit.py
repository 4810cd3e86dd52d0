"""numba for the simulator's kernels, its on-disk cache configured: kernel modules ``from sim.jit import numba``.

Numba's on-disk cache (``cache=True``) only notices edits to the file that
defines a function, not to the kernels it calls in other files, so a stale
kernel could survive an edit of, say, a policy. We therefore keep the cache in
a directory named after the sizes and modification times of the sources in
``sim/`` (under ``sim/__pycache__``, which git ignores), unless
``NUMBA_CACHE_DIR`` is set: any edit there starts a fresh cache. Only file
metadata is read, not contents, so importing :mod:`sim.jit` reads no file a stage
does not declare. numba reads the variable when it is first imported; if it
already was, its config is updated instead.

Copies of the project (the tests' throw-away workspaces, a copy made for an
experiment) each compile the kernels afresh, because numba keys
its cache by each source file's absolute path. With ``RIDEHAIL_NUMBA_CACHE`` set to
a directory, the cache is ``<dir>/numba-<hash>`` instead, the same hash of sizes
and modification times (so copies that keep modification times share it:
``cp -p``, ``rsync -a``, ``shutil.copy2``; a fresh checkout does not), and files are
keyed by their path inside the project
(:class:`sim.jit.ProjectRelativeLocator`): copies with the same sources
share one compiled set. Other hashes' directories are left in place there (another
copy may be using them).

:func:`configure` runs when this module is first imported, before any kernel is compiled.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

import numba
import numba.extending
from numba.core.caching import UserProvidedCacheLocator

ROOT = Path(__file__).resolve().parents[1]  # this copy of the project
SHARED_CACHE_ENV = "RIDEHAIL_NUMBA_CACHE"  # a directory shared by copies of the project (see above)
_LOCATOR = "sim.jit.ProjectRelativeLocator"


def configure() -> None:
    """Point numba's cache at the directory of this copy's sources (see the module docstring)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    root = ROOT / "sim"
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




def _without_owner(context, builder, ty, val):
    """An array value of type ``ty`` with the same data, shape and strides and no owner (meminfo and parent
    NULL); any other value as it is."""
    from numba.core import types

    if not isinstance(ty, types.Array):
        return val
    src = context.make_array(ty)(context, builder, value=val)
    out = context.make_array(ty)(context, builder)
    out.meminfo = context.get_constant_null(types.MemInfoPointer(types.voidptr))
    out.parent = context.get_constant_null(types.pyobject)
    for field in ("nitems", "itemsize", "data", "shape", "strides"):
        setattr(out, field, getattr(src, field))
    return out._getvalue()


@numba.extending.intrinsic
def borrow(typingctx, tup):
    """``tup``, a tuple of arrays and scalars (the simulator's state), with its arrays' owners dropped.

    Every binding of an array in compiled code, such as passing the state to a helper that numba inlines,
    costs an atomic increment of its owner's reference count, and its end a decrement: for every array of
    the state, at every level of helpers, at every decision, more than the simulation itself (see
    docs/performance.md). An array without an owner skips both (numba's NRT_incref and NRT_decref return
    at once on NULL). The kernels' entry points call this on the tuples they were given: their caller
    holds the arrays for the whole call, and nothing borrowed is returned or kept.
    """
    from numba.core import types

    if not isinstance(tup, types.BaseTuple):
        return None

    def codegen(context, builder, signature, args):
        (val,) = args
        out = context.get_constant_undef(tup)
        for i, ty in enumerate(tup.types):
            out = builder.insert_value(out, _without_owner(context, builder, ty, builder.extract_value(val, i)), i)
        return out

    return tup(tup), codegen


class ProjectRelativeLocator(UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR/<directory inside the project, parts joined by _>`` for the project's files.

    Used only with ``RIDEHAIL_NUMBA_CACHE``: numba's own locator names each source directory's cache
    after its absolute path, so two copies of the project never share compiled kernels. This one names
    it after the directory relative to the project root (``sim``, ``sim/policies``). numba still checks
    each cached function against the contents of the file that defines it; the hash of every ``sim``
    source in the cache directory's name covers the kernels a function inlines from other files.
    """

    @classmethod
    def get_suitable_cache_subpath(cls, py_file: str) -> str:
        try:
            rel = Path(py_file).resolve().parent.relative_to(ROOT)
        except ValueError:  # a file outside this project: numba's own naming
            return super().get_suitable_cache_subpath(py_file)
        return "_".join(rel.parts) or "root"


def one_blas_thread() -> None:
    """Run BLAS (the products numba's ``np.dot`` calls, in scipy's OpenBLAS) on one thread. Its products
    here are small (a policy network's layer for a few episodes), where a second thread costs more than
    it saves, and the stages already fill the cores with one process per core (two trainings on two)."""
    import scipy.linalg.cython_blas  # noqa: F401  (loads the library numba calls, so that the limit reaches it)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


configure()
one_blas_thread()

__all__ = ["borrow", "configure", "numba"]
