"""Bench tests' speed: the shipped suite on the model bench, with pytest-xdist workers.

Runs ``pneubench test --bench model -n N`` as a whole process (pytest's start, xdist's
workers, every test's bench, traces, plots and the HTML report unless ``--no-report``),
``--repeat`` times, and prints each wall time and the median beside the load average
(1 and 5 min) before and after, and the CPU time the run's processes used (children's
user + system).  The goal (issue 24): the suite in at most 60 s with ``-n 2`` on 2 cores,
lock-step.  Under other load the wall time stretches with the share of the cores the run
gets; the CPU time says what the suite itself costs.

Usage: python benchmarks/benchtest.py [--workers 2] [--repeat 1] [--no-report] [--bench model]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_S = 60.0


def run_once(bench: str, workers: int, report: bool) -> tuple[float, float, int]:
    """Wall s, CPU s of the run's processes, exit status."""
    with tempfile.TemporaryDirectory() as tmp:
        argv = [sys.executable, "-m", "host", "test", "--bench", bench, "-q",
                "--bench-out", str(Path(tmp) / "out")]  # fmt: skip
        if workers > 1:
            argv += ["-n", str(workers)]
        if not report:
            argv.append("--no-bench-report")
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        res = subprocess.run(argv, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if res.returncode != 0:
        print(res.stdout[-3000:], res.stderr[-2000:], file=sys.stderr)
    return wall, cpu, res.returncode


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--bench", default="model")
    p.add_argument("--no-report", action="store_true")
    args = p.parse_args()
    load0 = os.getloadavg()
    walls = []
    for i in range(args.repeat):
        wall, cpu, rc = run_once(args.bench, args.workers, not args.no_report)
        walls.append(wall)
        print(f"run {i + 1}: {wall:.1f} s wall, {cpu:.1f} s CPU, exit {rc}")
    load1 = os.getloadavg()
    median = statistics.median(walls)
    goal = "met" if median <= GOAL_S else "missed"
    print(
        f"suite on {args.bench}, -n {args.workers}, report {'off' if args.no_report else 'on'}: "
        f"median {median:.1f} s wall (goal <= {GOAL_S:g} s: {goal})"
        f"; load average before {load0[0]:.2f}/{load0[1]:.2f}, after {load1[0]:.2f}/{load1[1]:.2f}"
        f" (1/5 min) on {os.cpu_count()} cores"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
