"""What the Ray fan-out (sim/fanout.py) costs on this machine: start-up, memory, per-task overhead.

    python benchmarks/bench_fanout.py [--workers 2] [--tasks 20] [--json out.json]

Prints the time of ``ray.init`` for a local Ray of ``--workers`` CPUs, the first round of tasks
(workers start and import the project), a second round (warm workers: the per-task overhead),
the resident memory of every process Ray started (the raylet, the GCS, its agents and the
workers, from /proc), and the time of ``ray.shutdown``. Nothing here is a test: it prints
measured figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _tree_rss_mib(root_pid: int) -> tuple[float, int]:
    """Resident memory (MiB) and count of the processes descended from ``root_pid`` (itself excluded)."""
    parent, rss = {}, {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            status = (d / "status").read_text()
        except OSError:
            continue
        parent[int(d.name)] = int(fields[1])
        kb = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")), 0)
        rss[int(d.name)] = kb
    kids, frontier = set(), {root_pid}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier and p not in kids}
        kids |= frontier
    return sum(rss[p] for p in kids) / 1024, len(kids)


def _work(item: int, shared) -> int:
    import numpy as np  # what a real task imports anyway

    return int(np.sum(np.arange(item)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    t0 = time.perf_counter()
    import ray

    from sim import fanout

    t_import = time.perf_counter() - t0
    t0 = time.perf_counter()
    fanout._init(args.workers, None)
    t_init = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        fanout.run(_work, range(args.tasks), workers=args.workers)
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        fanout.run(_work, range(args.tasks), workers=args.workers)
        t_warm = time.perf_counter() - t0
        rss, procs = _tree_rss_mib(os.getpid())
    finally:
        t0 = time.perf_counter()
        ray.shutdown()
        t_down = time.perf_counter() - t0
    out = {
        "workers": args.workers, "tasks": args.tasks, "import_s": round(t_import, 3), "init_s": round(t_init, 3),
        "first_round_s": round(t_first, 3), "warm_round_s": round(t_warm, 3),
        "warm_per_task_ms": round(1e3 * t_warm / args.tasks, 2), "ray_processes": procs,
        "ray_rss_mib": round(rss, 1), "shutdown_s": round(t_down, 3), "cpus": os.cpu_count(),
    }
    print(f"Ray {ray.__version__} on {os.cpu_count()} CPUs, a local Ray of {args.workers} workers:\n"
          f"  import {t_import:.2f} s, ray.init {t_init:.2f} s, shutdown {t_down:.2f} s\n"
          f"  {args.tasks} tasks: first round {t_first:.2f} s (workers start), warm round {t_warm:.2f} s "
          f"({out['warm_per_task_ms']} ms per task)\n"
          f"  {procs} processes started by Ray, {rss:.0f} MiB resident in all")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
