import os
import tempfile
from pathlib import Path

# Matplotlib must never try to open a window in tests.
os.environ.setdefault("MPLBACKEND", "Agg")

# One numba cache for this process, its subprocesses and every throw-away copy of the project
# (tests/workspace.py): copies with the same sources then compile the kernels once, not once each
# (about a minute apiece). Set before anything imports sim (see sim/__init__.py).
os.environ.setdefault("RIDEHAIL_NUMBA_CACHE", str(Path(tempfile.gettempdir()) / "ridehail-numba-tests"))
