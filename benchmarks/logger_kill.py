"""What a killed ``pneubench log`` loses, per format: SIGKILL at random times, SIGTERM once.

One ``pneubench bus-server`` (127.0.0.1); per round, one logger per format
records a sender's numbered frames at ``--rate`` frames/s (the bench's own
traffic is about 400); each logger gets SIGKILL at its own random time
(seeded), and the traces are read back (:mod:`host.studies.faults.kill`).  Rounds
alternate the baseline, the logger without its periodic flush
(``--flush-interval 0``: python-can's buffers alone, as on main before), and
the default (``FLUSH_S``), so both see the same machine.  Last rounds send
SIGTERM instead: the trace must lack nothing.  The loss counts every frame
sent before the signal that the trace lacks, so it includes frames still on
their way through the bus server (on a loaded machine, its relay lags);
the "held" loss counts only frames a reference receiver already had at the
signal, which is what the logger's buffering is answerable for.

Printed per format and setting: kills, traces that read whole, loss median /
max in frames and ms, and the ratio of the default's max loss to the
baseline's; the machine's load average.

Usage: python benchmarks/logger_kill.py [--kills 20] [--rate 400] [--seed 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

# the checkout before this folder, whose firmware_c.py would shadow the firmware_c package
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from host.base.jsonfile import write_json  # noqa: E402
from host.bench.processes import self_command  # noqa: E402
from host.nodes.log import FLUSH_S  # noqa: E402
from host.studies.faults.kill import Kill, logger_kills  # noqa: E402

FORMATS = (".blf", ".asc", ".log", ".csv", ".trc")
SETTINGS = {"baseline (no flush)": 0.0, f"default (flush {FLUSH_S * 1e3:g} ms)": None}
TERM_ROUNDS = 3


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20, help="SIGKILLs per format and setting")
    ap.add_argument("--rate", type=float, default=400.0, help="frames/s sent (default 400)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    return ap.parse_args()


def trials(url: str, kills_each: int, rate: float, rng: random.Random) -> list[dict[str, Any]]:
    """The SIGKILL rounds, the settings alternating, then the SIGTERM rounds; every trial."""
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        flushes = list(SETTINGS.values())
        rounds = kills_each * len(flushes)
        for r in range(rounds):
            flush = flushes[r % len(flushes)]
            kills = [
                Kill(d / f"r{r}{suffix}", rng.uniform(1.0, 3.0), flush_s=flush)
                for suffix in FORMATS
            ]
            results += logger_kills(url, kills, rate_fps=rate)
            print(f"round {r + 1}/{rounds} done", file=sys.stderr, flush=True)
        for r in range(TERM_ROUNDS):
            terms = [
                Kill(d / f"t{r}{suffix}", rng.uniform(1.0, 3.0), signal.SIGTERM)
                for suffix in FORMATS
            ]
            results += logger_kills(url, terms, rate_fps=rate)
    return results


def on_a_bus_server(run: Callable[[str], list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """``run(url)`` with one ``pneubench bus-server`` up, stopped afterwards."""
    server = subprocess.Popen(
        self_command("bus-server", "--port", "0"),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    assert server.stdout is not None
    url = server.stdout.readline().decode().strip()
    try:
        return run(url)
    finally:
        server.terminate()
        server.wait()


def entry_of(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One format and setting's SIGKILL trials, summarized."""
    losses = [x["lost"] for x in rows]
    held = [x["lost_held"] for x in rows]
    return {
        "kills": len(rows),
        "readable": sum(x["readable"] for x in rows),
        "lost_median": statistics.median(losses),
        "lost_max": max(losses),
        "held_median": statistics.median(held),
        "held_max": max(held),
        "held_max_ms": max(x["lost_held_ms"] for x in rows),
    }


def summarize(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Per format and setting, the SIGKILL trials' summary, each printed as a row."""
    print(
        f"{'format':7} {'setting':24} {'kills':>5} {'read':>5} {'lost med/max':>13} "
        f"{'held med/max':>13} {'held max ms':>11} {'x baseline':>10}"
    )
    summary: dict[str, Any] = {}
    for suffix in FORMATS:
        base_max = None
        for name, flush in SETTINGS.items():
            entry = entry_of(
                [
                    x
                    for x in results
                    if x["format"] == suffix and x["signal"] == "SIGKILL" and x["flush_s"] == flush
                ]
            )
            if flush == 0.0:
                base_max = entry["held_max"]
            ratio = f"{entry['held_max'] / base_max:.2f}" if flush != 0.0 and base_max else "-"
            summary[f"{suffix} {name}"] = entry
            print(
                f"{suffix:7} {name:24} {entry['kills']:>5} {entry['readable']:>5} "
                f"{entry['lost_median']:>6g} / {entry['lost_max']:<4} "
                f"{entry['held_median']:>6g} / {entry['held_max']:<4} "
                f"{entry['held_max_ms']:>11} {ratio:>10}"
            )
    return summary


def main() -> int:
    args = parse_args()
    rng = random.Random(args.seed)
    results = on_a_bus_server(lambda url: trials(url, args.kills, args.rate, rng))
    load = os.getloadavg()
    print(f"\nload average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {args.rate:g} frames/s")
    summary = summarize(results)
    for x in results:
        if x["signal"] == "SIGTERM":
            print(
                f"{x['format']:7} SIGTERM: lost {x['lost']} of {x['sent_before']}, "
                f"readable {x['readable']}"
            )
    if args.json:
        write_json(
            args.json,
            {"rate_fps": args.rate, "load_average": load, "summary": summary, "trials": results},
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
