"""Every policy of :mod:`sim.policies`, found by module: what params, evaluation and the reports list.

Importing this module imports every module of the package (found with
:mod:`pkgutil`, so a new policy needs no line here); each registers its class
by name (:data:`sim.policies.base.REGISTRY`). The stages that import it depend
on the whole ``sim/policies`` directory in ``dvc.yaml``, so nothing is hidden
from ``dvc status``.
"""

from __future__ import annotations

import importlib
import pkgutil

import sim.policies as package
from common.errors import UserError
from sim.policies.base import REGISTRY, Policy, PolicyConfig

_NOT_POLICIES = {"base", "kernels", "registry"}

# The paper's order (its tables list PPO, then the benchmarks, None last); other policies follow by name.
_PAPER_ORDER = ("PPO", "MaxWeight", "BackPressure", "Proportional", "CostSensitive", "None")

for _info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
    if _info.name not in _NOT_POLICIES and not _info.name.startswith("_"):
        importlib.import_module(f"{package.__name__}.{_info.name}")

#: Every policy by name: the paper's, in its order, then any others by name.
POLICIES: dict[str, type[Policy]] = {
    name: REGISTRY[name]
    for name in sorted(REGISTRY, key=lambda n: (_PAPER_ORDER.index(n) if n in _PAPER_ORDER else len(_PAPER_ORDER), n))
}

#: The policies that need no training (every benchmark of the paper, and None).
BENCHMARKS: tuple[str, ...] = tuple(name for name, cls in POLICIES.items() if not cls.learned)


def check_names(names, where: str = "eval.policies") -> list[str]:
    """``names`` as a list, or a UserError naming the first unknown one."""
    for name in names:
        if name not in POLICIES:
            raise UserError(f"{where}: unknown policy {name!r}; expected one of {', '.join(POLICIES)}")
    return list(names)


def make_policy(name: str, scenario, config: PolicyConfig) -> Policy:
    check_names([name], "policy")
    return POLICIES[name](scenario, config)
