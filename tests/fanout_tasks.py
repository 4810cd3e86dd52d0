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


def print_progress(item: int, shared) -> int:
    """Lines that differ only in their numbers, as the training's progress lines do."""
    import sys
    import time

    for it in range(3):
        print(f"[1000] it {it + 1}/3 seed {item} wait 0.{item}{it} min", file=sys.stderr, flush=True)
        time.sleep(0.2)
    return item


def mark_then_sleep(item: int, folder: str) -> int:
    """Leave a file named after the item in ``folder`` once running, then outlast any test."""
    import time
    from pathlib import Path

    (Path(folder) / str(item)).touch()
    time.sleep(600)
    return item
