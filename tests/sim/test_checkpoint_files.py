"""A damaged policy or checkpoint file is one line naming it (sim/ppo/checkpoint.py), not torch's traceback."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from common.errors import UserError
from sim.ppo import checkpoint


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "policy.pt"
    checkpoint.save(path, {"format": 1, "agent": {"w": torch.arange(1000, dtype=torch.float32)}})
    return path


def test_a_whole_file_loads(good):
    assert checkpoint.load(good)["agent"]["w"][-1] == 999


@pytest.mark.parametrize("damage", ["truncated", "empty", "pickled list", *(f"random {k}" for k in range(20))])
def test_a_damaged_file_is_one_user_error_naming_it(good, damage):
    data = good.read_bytes()
    if damage == "truncated":
        good.write_bytes(data[: len(data) // 2])
    elif damage.startswith("random"):  # seeded: random bytes fail torch.load in many ways, each one a case
        good.write_bytes(np.random.default_rng(int(damage.split()[1])).bytes(len(data)))
    elif damage == "empty":
        good.write_bytes(b"")
    else:
        torch.save([1, 2, 3], good)
    with pytest.raises(UserError, match=rf"{good}: not a (readable )?policy or checkpoint file"):
        checkpoint.load(good)
