"""What the machine can hold: the memory a stage may count on, checked before a batch is allocated.

A batch of simulated episodes holds every passenger of every episode at once
(:func:`sim.core.episode_bytes`), so a large ``eval.episodes``, ``ppo.episodes_per_iteration`` or a
long horizon can ask for more than the machine has; numpy would then fail with a ``MemoryError``
after minutes of work, or the kernel kill the stage. The stages compare their estimate with Linux's
``MemAvailable`` first and refuse in one line.
"""

from __future__ import annotations

from pathlib import Path

from common.errors import UserError

MEMINFO = Path("/proc/meminfo")


def available_bytes(meminfo: Path | None = None) -> int | None:
    """The memory available to a new process (``MemAvailable``), or None where the system does not say."""
    meminfo = MEMINFO if meminfo is None else meminfo
    try:
        for line in meminfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key == "MemAvailable":
                return int(value.split()[0]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_memory(need: int, what: str, knobs: str, meminfo: Path | None = None) -> None:
    """A one-line UserError where ``need`` bytes exceed what is available; ``knobs``: what lowers the need."""
    meminfo = MEMINFO if meminfo is None else meminfo
    have = available_bytes(meminfo)
    if have is not None and need > have:
        raise UserError(f"{what} would need about {need / 2**30:.1f} GiB of memory at once and this machine has "
                        f"{have / 2**30:.1f} GiB available ({meminfo}: MemAvailable); {knobs}")
