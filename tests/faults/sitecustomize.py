"""Fault injection for tests/test_faults.py: SIGKILL a stage at its k-th ``os.replace``.

Put this directory on PYTHONPATH and set ``RIDEHAIL_KILL_AT_REPLACE=k`` to kill
the process (no cleanup, no ``finally``) just before its k-th call of
``os.replace``, the call that moves an output into place; with
``RIDEHAIL_COUNT_REPLACE=FILE`` each call appends the target's path to FILE
instead, so a test can learn how many there are.
"""

import os
import signal


def _install() -> None:
    kill_at = int(os.environ.get("RIDEHAIL_KILL_AT_REPLACE") or 0)
    count_file = os.environ.get("RIDEHAIL_COUNT_REPLACE")
    if not kill_at and not count_file:
        return
    real = os.replace
    calls = [0]

    def replace(src, dst, *args, **kwargs):
        calls[0] += 1
        if count_file:
            with open(count_file, "a") as f:
                f.write(f"{os.fspath(dst)}\n")
        if calls[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(src, dst, *args, **kwargs)

    os.replace = replace


_install()
