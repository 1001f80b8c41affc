"""The fault behaviour of issue 12, measured at full length: docs/faults.md's figures.

Each experiment runs on the in-process bench in lock-step (deterministic,
seeded) beside the fault-free run where a comparison is asked for:

1. ``loss``: 10 % random loss of position frames, paper-tracking (20 s), over
   ``--seeds`` seeds: SAFE entries (each a burst of three or more lost
   frames), time to SAFE, the largest settled error against the fault-free
   run, ISE;
2. ``silent``: the plant silent at 100 random instants (50 ms each) of a 60 s
   run: SAFE entries, time to SAFE, recoveries, stale ticks;
3. ``bits``: every 1- and 2-bit error of every cyclic frame (exhaustive), the
   undetected share of 3-bit errors per frame length (exhaustive) beside 2^-8,
   and the share measured with 3-bit flips injected for 60 s;
4. ``stale``: duplicates, delays, reorders, replays of several ages and a
   frozen counter on the firmware's inputs: injected, refused, stale ticks;
5. ``flood``: unknown-id floods and malformed frames of every kind at 75 per
   period at the firmware (a 1 Mbit/s bus carries about 74 8-byte frames in
   10 ms) and 10 at the plant, for 60 s: injected, counted, the run's results
   against the fault-free run, wall time, memory;
6. ``xcp``: 1000 calibration pushes with 10 % of the slave's responses lost:
   outcomes, untrue reports, ticks on a mixed set, the final set.

Usage: python benchmarks/faults.py [--only loss,silent,...] [--seeds 5] [--pushes 1000]
       [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import dbc
from host.analysis.metrics import decode
from host.analysis.trace import read
from host.base.jsonfile import write_json
from host.interfaces.faultspec import parse
from host.scenarios.scenario import load
from host.studies.faults.crc import missed_in_frames, undetected_patterns
from host.studies.faults.run import one_run, run_faults, stale_ticks
from host.studies.faults.xcp import pushes_under_loss

CYCLIC = dbc.PROTECTED_FRAME_IDS


def _faulted(tmp: Path, scenario: str, faults: list[str], duration: float, seed: int = 1):
    r = one_run(
        load(scenario, duration_s=duration),
        tuple(map(parse, faults)),
        seed=seed,
        out_dir=tmp / faults[0].split(":")[0],
    )
    return r.metrics, decode(read(r.trace_path))


def loss(tmp: Path, seeds: int) -> dict[str, Any]:
    rows = []
    for seed in range(seeds):
        r = run_faults(
            load("paper-tracking"),
            (parse("drop:p=0.1,ids=0x100"),),
            seed=seed,
            out_dir=tmp / f"loss{seed}",
            plots=False,
        )
        (entry,) = r["injected"].values()
        bursts = sum(1 for a, b in entry["affected_periods"] if b - a + 1 >= 3)
        st = r["tracking"]["settled_max_abs_error_m"]
        rows.append(
            {
                "seed": seed,
                "lost": entry["injected"]["dropped"],
                "bursts_of_3_or_more": bursts,
                "safe_entries": r["safe"]["entries"],
                "time_to_safe_max_s": r["safe"]["time_to_safe_s"]["max"],
                "settled_error_clean_m": st["clean"],
                "settled_error_faulted_m": st["faulted"],
                "ise_clean": r["tracking"]["clean"]["ise_m2s"],
                "ise_faulted": r["tracking"]["faulted"]["ise_m2s"],
                "final_state": r["safe"]["final_state"],
                "stale_ticks": r["stale_ticks"],
            }
        )
        print(f"  loss seed {seed}: {rows[-1]}", flush=True)
    return {"runs": rows}


def silent(tmp: Path) -> dict[str, Any]:
    r = run_faults(
        load("paper-tracking", duration_s=60),
        (parse("silent:node=plant,at=100,for=0.05"),),
        seed=1,
        out_dir=tmp / "silent",
        plots=True,
    )
    out = {k: r["safe"][k] for k in ("entries", "recoveries", "time_to_safe_s", "final_state")}
    out["time_to_safe_s"] = {k: v for k, v in out["time_to_safe_s"].items() if k != "each"}
    out["stale_ticks"] = r["stale_ticks"]
    out["settled_error_m"] = r["tracking"]["settled_max_abs_error_m"]
    out["plot"] = r.get("plot")
    return out


def bits(tmp: Path) -> dict[str, Any]:

    out: dict[str, Any] = {"exhaustive_1_2_bit": {}, "three_bit": {}}
    for frame_id in CYCLIC:
        missed, total = missed_in_frames(frame_id, dbc.frame_length(frame_id), (1, 2), 4)
        out["exhaustive_1_2_bit"][f"0x{frame_id:03X}"] = {"patterns": total, "missed": missed}
    for n in sorted({dbc.frame_length(i) for i in CYCLIC}):
        missed, total = undetected_patterns(dbc.PLANT_FEEDBACK_ID, n, 3)
        out["three_bit"][f"{n} bytes"] = {
            "patterns": total,
            "missed": missed,
            "rate": missed / total,
            "random_8_bit": 2**-8,
        }
    m, _ = _faulted(tmp, "paper-tracking", ["bitflip:bits=3,p=0.3"], 60)
    (entry,) = m["faults"]["faults"].values()
    corrupted = entry["injected"]["corrupted"]
    crc = m["nodes"]["firmware"]["rejected"].get("crc", 0)
    out["measured_three_bit"] = {
        "corrupted": corrupted,
        "passed_crc": corrupted - crc,
        "rate": (corrupted - crc) / corrupted,
        "refused_later": m["nodes"]["firmware"]["rejected"],
    }
    return out


def stale(tmp: Path) -> dict[str, Any]:
    out = {}
    for fault in [
        "duplicate:p=0.3,ids=0x100/0x120",
        "delay:p=0.1,periods=2,ids=0x100/0x120",
        "reorder:p=0.1,ids=0x100/0x120",
        "freeze-counter:ids=0x100/0x120,from=5,to=6",
        *(f"replay:p=0.3,age={a},ids=0x100/0x120" for a in (1, 2, 13, 14, 15, 16, 17, 31, 32)),
    ]:
        m, s = _faulted(tmp, "paper-tracking", [fault], 20)
        (entry,) = m["faults"]["faults"].values()
        out[fault] = {
            "injected": entry["injected"],
            "refused": m["nodes"]["firmware"]["rejected"],
            "stale_ticks": stale_ticks(s),
            "safe_entries": m["nodes"]["firmware"]["timeouts"],
        }
        print(f"  {fault}: {out[fault]}", flush=True)
    return out


def flood(tmp: Path) -> dict[str, Any]:
    faults = [
        "flood:rate=40",
        *(f"malformed:kind={k},rate=7" for k in ("length", "remote", "extended", "fd", "error")),
        "malformed:node=plant,kind=length,rate=5",
        "malformed:node=plant,kind=extended,rate=5",
    ]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    r = run_faults(
        load("paper-tracking", duration_s=60),
        tuple(parse(f) for f in faults),
        seed=1,
        out_dir=tmp / "flood",
        plots=False,
    )
    wall = time.perf_counter() - t0
    injected = sum(e["injected"].get("injected", 0) for e in r["injected"].values())
    det = r["detected"]
    counted = sum(
        sum(det[n]["rejected"].values()) + sum(det[n]["dropped"].values())
        for n in ("plant", "firmware")
    )
    fw_runs = [json.loads(Path(p).read_text())["nodes"]["firmware"] for p in r["runs"].values()]
    return {
        "injected": injected,
        "counted_rejected_or_dropped": counted,
        "ignored_unknown_ids": fw_runs[1]["ignored_frames"] - fw_runs[0]["ignored_frames"],
        "max_position_difference_m": r["tracking"]["max_position_difference_m"],
        "same_results": r["tracking"]["clean"] == r["tracking"]["faulted"],
        "safe_entries": r["safe"]["entries"],
        "wall_s_both_runs": round(wall, 1),
        "max_rss_growth_mb": round(
            (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024, 1
        ),
    }


def xcp(pushes: int) -> dict[str, Any]:
    return pushes_under_loss(pushes, loss=0.1, seed=1, timeout=0.005)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="loss,silent,bits,stale,flood,xcp")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--pushes", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=None, help="keep the runs (and plots) here")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    which = [w.strip() for w in args.only.split(",") if w.strip()]
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = args.out or Path(tmpdir)
        for name in which:
            t0 = time.perf_counter()
            print(f"{name} ...", flush=True)
            if name == "loss":
                results[name] = loss(tmp, args.seeds)
            elif name == "silent":
                results[name] = silent(tmp)
            elif name == "bits":
                results[name] = bits(tmp)
            elif name == "stale":
                results[name] = stale(tmp)
            elif name == "flood":
                results[name] = flood(tmp)
            elif name == "xcp":
                results[name] = xcp(args.pushes)
            else:
                ap.error(f"unknown experiment {name!r}")
            print(
                f"{name} ({time.perf_counter() - t0:.0f} s): "
                f"{json.dumps(results[name], default=str)[:2000]}",
                flush=True,
            )
    load_avg = os.getloadavg()
    print(f"load average {load_avg[0]:.2f} {load_avg[1]:.2f} {load_avg[2]:.2f}")
    if "loss" in results:
        runs = results["loss"]["runs"]
        print(
            "loss: SAFE entries == bursts of >= 3 in every seed:",
            all(r["safe_entries"] == r["bursts_of_3_or_more"] for r in runs),
            "; largest settled error change, mm:",
            max(abs(r["settled_error_faulted_m"] - r["settled_error_clean_m"]) for r in runs) * 1e3,
            "; median SAFE entries:",
            statistics.median(r["safe_entries"] for r in runs),
        )
    if args.json:
        write_json(args.json, {"load_average": load_avg, **results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
