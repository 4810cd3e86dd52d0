"""RIDEHAIL_NUMBA_CACHE: copies of the project with the same sim sources share one numba cache, keyed
by each file's place in the project; a copy whose sources differ gets its own."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tests.helpers import REPO

SHOW = ("import os, sim.jit, numba; from sim.jit import ProjectRelativeLocator as L; "
        "print(numba.config.CACHE_DIR); print(numba.config.CACHE_LOCATOR_CLASSES); "
        "print(L.get_suitable_cache_subpath(os.path.join('sim', 'policies', 'maxweight.py')))")


def _copy(dest: Path) -> Path:
    shutil.copytree(REPO / "sim", dest / "sim", copy_function=shutil.copy2,
                    ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _show(root: Path, shared: Path | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_") and k != "RIDEHAIL_NUMBA_CACHE"}
    env["PYTHONPATH"] = str(root)
    if shared is not None:
        env["RIDEHAIL_NUMBA_CACHE"] = str(shared)
    r = subprocess.run([sys.executable, "-c", SHOW], cwd=root, env=env, capture_output=True, text=True, check=True)
    return r.stdout.splitlines()


def test_copies_with_the_same_sources_share_one_cache_and_an_edit_gets_its_own(tmp_path):
    a, b = _copy(tmp_path / "a"), _copy(tmp_path / "b")
    shared = tmp_path / "cache"
    cache_a, locator, subpath = _show(a, shared)
    assert Path(cache_a).parent == shared and Path(cache_a).name.startswith("numba-")
    assert locator == "sim.jit.ProjectRelativeLocator"
    assert subpath == "sim_policies"  # the same in every copy, where numba's own name hashes the absolute path
    assert _show(b, shared)[0] == cache_a
    edited = b / "sim" / "policies" / "maxweight.py"
    edited.write_text(edited.read_text() + "\n# edited\n")
    assert _show(b, shared)[0] != cache_a  # a kernel another file inlines may have changed
    assert (shared / Path(cache_a).name).is_dir()  # the shared directory keeps the other copy's cache


def test_without_the_variable_each_copy_keeps_its_own_cache_in_tree(tmp_path):
    a = _copy(tmp_path / "a")
    cache, locator, _ = _show(a, None)
    assert Path(cache).parent == a / "sim" / "__pycache__" and locator in ("", "None")


# The policy network's logits and value on fixed inputs, printed as a digest (tests below).
ACT = """
import hashlib
import numpy as np, torch
from sim.ppo import actor
from sim.ppo.agent import Agent, SharedAgent
rng = np.random.default_rng(0)
n, k = 20, 19
nbr = np.array([rng.permutation([j for j in range(n) if j != i])[:k] for i in range(n)])
ctx = {"nbr": nbr, "dnorm": rng.random((n, k)).astype(np.float32), "static": rng.random((n, 2)).astype(np.float32)}
torch.manual_seed(0)
h = hashlib.sha256()
for agent in (SharedAgent(ctx, 6, 0), Agent(6 * n, n, k + 1)):
    params, layout = actor.pack(agent)
    nb, dn, st = actor.context(agent, n, k)
    for _ in range(20):
        o = rng.standard_normal((8, 6 * n)).astype(np.float32)
        out, val = np.empty((8, n, k + 1), np.float32), np.zeros(8, np.float32)
        actor.forward(o, params, layout, nb, dn, st, out, val)
        h.update(out.tobytes() + val.tobytes())
print(h.hexdigest())
"""


def test_the_actor_acts_the_same_compiled_afresh_and_loaded_from_the_cache(tmp_path):
    """A stage that compiles the policy network and one that loads it from numba's cache must act alike:
    with fastmath's reassociation the two gave different logits (and so different training runs)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(REPO), RIDEHAIL_NUMBA_CACHE=str(tmp_path / "cache"))

    def digest() -> tuple[str, str]:
        r = subprocess.run([sys.executable, "-c", ACT], cwd=REPO, env={**env, "NUMBA_DEBUG_CACHE": "1"},
                           capture_output=True, text=True, check=True)
        return r.stdout.splitlines()[-1], r.stdout

    fresh, log_fresh = digest()
    cached, log_cached = digest()
    assert "data saved" in log_fresh and "data saved" not in log_cached  # compiled, then loaded
    assert fresh == cached
