"""Module-level functions for tests/sim/test_fanout.py: Ray workers import them by name."""

from __future__ import annotations

import os

from common.errors import UserError


def square_plus(item: int, shared: int) -> tuple[int, int]:
    return item * item + shared, os.getpid()


def fail_on_three(item: int, shared) -> int:
    if item == 3:
        raise UserError("params.yaml: item 3 is not allowed")
    return item
