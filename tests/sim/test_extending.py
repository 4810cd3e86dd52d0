"""docs/extending.md's examples: a new policy is one file, a compiled one too, and params, evaluation and
the report pick them up.

The examples are taken from the page itself, saved as new modules of ``sim/policies`` in a throw-away
copy of the project, and run there as a user would: validation of ``eval.policies``, the evaluate
stage, the report's colours. The compiled policy makes the Python one's decisions, so their episodes
are the same, number for number.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import pytest

from sim.scenario import write_model_dir
from tests import params as P
from tests.helpers import REPO
from tests.scenarios import random_scenario
from tests.workspace import project_files

pytestmark = pytest.mark.slow


def examples() -> dict[str, str]:
    """{file name: source} of every policy module docs/extending.md tells the user to save."""
    text = (REPO / "docs" / "extending.md").read_text()
    out = {}
    for m in re.finditer(r"save this as\s+`sim/policies/(\w+\.py)`:\s*```python\n(.*?)```", text, re.S | re.I):
        out[m.group(1)] = m.group(2)
    return out


def test_the_documented_policies_are_one_module_each_and_the_compiled_one_is_the_same(tmp_path):
    found = examples()
    assert set(found) == {"nearest_idle.py", "nearest_idle_fast.py"}
    root = tmp_path / "project"
    for rel in project_files():
        if rel.split("/")[0] in ("common", "config", "pipeline", "sim", "reports") or rel == "params.yaml":
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, root / rel)
    for name, code in found.items():
        (root / "sim" / "policies" / name).write_text(code)
        assert len(code.splitlines()) < 50
    assert "NearestIdle" not in (root / "sim" / "runner.py").read_text()  # the runner names no policy

    model = write_model_dir(random_scenario(7, n=5, rate=0.3, max_tt=300), root / "model")
    P.write(root, {"sim.horizon_s": 2000, "sim.neighbors": 3, "eval.episodes": 2, "eval.fleets": [40],
                   "eval.policies": ["NearestIdle", "NearestIdleFast", "None"], "ray.workers": 1})

    def py(*args):
        return subprocess.run([sys.executable, *args], cwd=root, capture_output=True, text=True, timeout=600)

    check = py("-m", "config", "params.yaml")
    assert check.returncode == 0, check.stderr
    run = py("-m", "sim.evaluate", "--model-dir", str(model), "--out", "out")
    assert run.returncode == 0, run.stderr[-3000:]
    met = json.loads((root / "out" / "metrics.json").read_text())
    fm = met["fleets"]["40"]
    assert list(fm) == ["NearestIdle", "NearestIdleFast", "None"]
    assert fm["NearestIdle"]["rebalance_trips"] > 0 and fm["None"]["rebalance_trips"] == 0
    assert fm["NearestIdle"]["arrivals"] == fm["None"]["arrivals"]  # the same passengers
    slow, fast = (dict(fm[k], paper_episode=None) for k in ("NearestIdle", "NearestIdleFast"))
    assert slow == fast  # the compiled decisions are the Python ones
    colours = py("-c", "import json; from reports.report_results import COLORS, set_policies; "
                       "set_policies(json.load(open('out/metrics.json'))['policies']); print(COLORS['NearestIdle'])")
    assert colours.returncode == 0 and re.fullmatch(r"#[0-9a-f]{6}\n", colours.stdout), colours.stderr

    # Without the module, the same params are an error that names the key and the known policies.
    (root / "sim" / "policies" / "nearest_idle.py").unlink()
    missing = py("-m", "config", "params.yaml")
    assert missing.returncode == 2
    assert "'eval.policies': unknown policy 'NearestIdle'" in missing.stderr and "MaxWeight" in missing.stderr
    assert "Traceback" not in missing.stderr
