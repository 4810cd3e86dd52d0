"""numba's on-disk cache keyed by a source file's place in the project, not its absolute path.

Used only with ``RIDEHAIL_NUMBA_CACHE`` (see :mod:`sim`): numba's own locator names each
source directory's cache after its absolute path, so two copies of the project never share
compiled kernels. This one names it after the directory relative to the project root
(``sim``, ``sim/policies``). numba still checks each cached function against the
contents of the file that defines it; the hash of every ``sim`` source in the cache
directory's name covers the kernels a function inlines from other files.
"""

from __future__ import annotations

from pathlib import Path

from numba.core.caching import UserProvidedCacheLocator

ROOT = Path(__file__).resolve().parents[1]  # this copy of the project


class ProjectRelativeLocator(UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR/<directory inside the project, parts joined by _>`` for the project's files."""

    @classmethod
    def get_suitable_cache_subpath(cls, py_file: str) -> str:
        try:
            rel = Path(py_file).resolve().parent.relative_to(ROOT)
        except ValueError:  # a file outside this project: numba's own naming
            return super().get_suitable_cache_subpath(py_file)
        return "_".join(rel.parts) or "root"
