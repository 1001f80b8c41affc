"""What the socketcan VM costs: its boot, and the bench's work inside it against the host.

One run measures the same things on the host and inside the VM of the socketcan tier
(``.ci/vm/boot``: User-mode Linux over the host's filesystem), each as the median of
``--repeat`` tries, in the same run, with the load average noted:

- ``boot_s``: from starting the VM's kernel to the guest's first command (the host's
  clock on both ends: the guest's clock is the host's);
- ``python_start_s``: ``python -c pass``; ``cli_start_s``: ``pneubench plant --help``
  (python-can, cantools, numpy and the bench imported: what each node pays to start);
- ``syscall_us``: one ``os.stat`` (every guest system call goes through the UML kernel);
- ``timer_late_ms``: how late a 1 ms ``select`` wakes (p50, p99): what a node's grid
  meets between its deadlines;
- ``lockstep_tick_ms``: wall time per tick of a 2 s lock-step run of paper-tracking on
  the in-process bus (the nodes' computing, no system calls to speak of).

The ratios VM / host are what emulation costs; the socketcan tier's real-time tests run
with ``--time-scale 4`` from them (tests/host/interfaces/test_socketcan.py).

Usage: python benchmarks/socketcan_vm.py [--repeat 5] [--json FILE]
       (inside: python benchmarks/socketcan_vm.py --measure FILE)
"""

from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _timed(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True)
    return time.perf_counter() - t0


def _median(f: Any, n: int) -> float:
    return statistics.median(f() for _ in range(n))


def _syscall_us(n: int = 20000) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        os.stat("/")
    return (time.perf_counter() - t0) / n * 1e6


def _timer_late_ms(n: int = 300) -> dict[str, float]:
    late = []
    for _ in range(n):
        t0 = time.perf_counter()
        select.select([], [], [], 0.001)
        late.append((time.perf_counter() - t0 - 0.001) * 1e3)
    late.sort()
    return {"p50": round(late[n // 2], 3), "p99": round(late[int(n * 0.99)], 3)}


def _lockstep_tick_ms() -> float:
    from host.bench.lockstep import BenchOptions, run  # deferred: the bench, in --measure only
    from host.scenarios.scenario import load

    sc = load("paper-tracking", duration_s=2.0)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run(BenchOptions(sc, Path(d), plots=False, trace_name=None, plant="pure"))
        return (time.perf_counter() - t0) / sc.n_ticks * 1e3


def measure(repeat: int) -> dict[str, Any]:
    py = sys.executable
    return {
        "load_avg": round(os.getloadavg()[0], 2),
        "python_start_s": round(_median(lambda: _timed([py, "-c", "pass"]), repeat), 3),
        "cli_start_s": round(
            _median(lambda: _timed([py, "-P", "-m", "host", "plant", "--help"]), repeat), 3
        ),
        "syscall_us": round(_median(_syscall_us, repeat), 2),
        "timer_late_ms": _timer_late_ms(),
        "lockstep_tick_ms": round(_median(_lockstep_tick_ms, repeat), 3),
    }


def in_vm(repeat: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        started = time.time()
        cmd = [
            "sh",
            "-c",
            f'date +%s.%N > {out}/first; exec "$0" "$@"',
            sys.executable,
            __file__,
            "--measure",
            str(out / "vm.json"),
            "--repeat",
            str(repeat),
        ]
        subprocess.run([str(ROOT / ".ci" / "vm" / "boot"), str(out), "--", *cmd], check=True)
        result = json.loads((out / "vm.json").read_text())
        result["boot_s"] = round(float((out / "first").read_text()) - started, 2)
        result["vm_total_s"] = float((out / "vm-seconds").read_text())
        return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--measure", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    if args.measure is not None:
        args.measure.write_text(json.dumps(measure(args.repeat)))
        return 0
    host = measure(args.repeat)
    vm = in_vm(args.repeat)
    ratios = {
        k: round(vm[k] / host[k], 1)
        for k in ("python_start_s", "cli_start_s", "syscall_us", "lockstep_tick_ms")
        if host[k]
    }
    result = {"host": host, "vm": vm, "vm_over_host": ratios}
    print(json.dumps(result, indent=1))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
