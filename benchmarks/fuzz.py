"""Long fuzzing runs: 10^5 cases per target, the rate, and what broke.

Every target of :mod:`host.studies.faults.fuzz` (both nodes, every frame codec, the
XCP slave, the scenario and gains-file loaders, the trace reader and the
report's metrics) gets ``--cases`` Hypothesis cases (generation only, no
shrinking, no database, so the count is the count of inputs tried).  The
loaders and the trace reader also get, in the same count, mutations of
valid inputs (the shipped scenarios, a saved gains set, a short trace in
every format), which reach deeper than random bytes.  A finding is an input
answered otherwise than documented; each distinct one (by its first line) is
printed with one input that shows it.

Printed per target: cases run, cases per second, findings; and the machine's
load average.

Usage: python benchmarks/fuzz.py [--cases 100000] [--targets firmware,xcp,...] [--json FILE]
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path
from typing import Any

import can
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

import dbc
from firmware_model.params import Params
from host.base.jsonfile import write_json
from host.gains.files import to_json
from host.studies.faults import fuzz


def seeds() -> dict[str, list[Any]]:
    """Valid inputs to mutate, per target."""
    scen = [
        p.read_bytes()
        for p in resources.files("host.scenarios").iterdir()
        if p.name.endswith(".toml")
    ]
    import json

    gains = [json.dumps(to_json(Params())).encode()]
    msgs = [
        can.Message(timestamp=k * 0.01, arbitration_id=i, data=bytes(8), is_extended_id=False)
        for k in range(20)
        for i in (dbc.PLANT_FEEDBACK_ID, dbc.SETPOINT_ID)
    ]
    with tempfile.TemporaryDirectory() as tmp:
        traces = list(fuzz.valid_traces(msgs, Path(tmp)).items())
    return {"scenario": scen, "gains_file": gains, "trace": traces}


def strategy(name: str, base: Any, corpus: dict[str, list[Any]]) -> Any:
    if name not in corpus:
        return base

    def mutated(rnd: random.Random) -> Any:
        seed = rnd.choice(corpus[name])
        if name == "trace":
            suffix, data = seed
            return suffix, fuzz.mutate(data, rnd, 8)
        return fuzz.mutate(seed, rnd, 8)

    return st.one_of(base, st.randoms(use_true_random=False).map(mutated))


def run_target(name: str, cases: int, corpus: dict[str, list[Any]], progress: Any) -> dict:
    target = fuzz.TARGETS[name]
    findings: dict[str, str] = {}
    count = [0]
    task = progress.add_task(name, total=cases)

    @settings(
        max_examples=cases,
        phases=[Phase.generate],
        database=None,
        deadline=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(strategy(name, fuzz.strategies()[name], corpus))
    def one(case: Any) -> None:
        count[0] += 1
        if count[0] % 200 == 0:
            progress.update(task, completed=count[0])
        try:
            target(case)
        except fuzz.Finding as exc:
            findings.setdefault(str(exc).splitlines()[0][:200], repr(case)[:300])

    t0 = time.perf_counter()
    one()
    wall = time.perf_counter() - t0
    progress.update(task, completed=cases)
    return {
        "cases": count[0],
        "wall_s": round(wall, 1),
        "cases_per_s": round(count[0] / wall, 1),
        "findings": findings,
    }


def main() -> int:
    import logging

    logging.getLogger("can").setLevel(logging.CRITICAL)  # the readers log every bad line
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100_000)
    ap.add_argument("--targets", default=",".join(fuzz.TARGETS))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    names = [n.strip() for n in args.targets.split(",") if n.strip()]
    unknown = set(names) - set(fuzz.TARGETS)
    if unknown:
        ap.error(f"unknown target(s): {', '.join(sorted(unknown))}")
    corpus = seeds()
    out: dict[str, Any] = {}
    with Progress(
        TextColumn("{task.description:14}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeRemainingColumn(),
    ) as progress:
        for name in names:
            out[name] = run_target(name, args.cases, corpus, progress)
    load = os.getloadavg()
    print(f"\nload average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"{'target':14} {'cases':>8} {'cases/s':>9} {'findings':>8}")
    for name, r in out.items():
        print(f"{name:14} {r['cases']:>8} {r['cases_per_s']:>9} {len(r['findings']):>8}")
        for first_line, case in r["findings"].items():
            print(f"  - {first_line}\n    e.g. {case}")
    if args.json:
        write_json(args.json, {"load_average": load, "targets": out})
    return 1 if any(r["findings"] for r in out.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
