"""The C firmware against the Python model: 10^6 random steps bit-exact, the scenarios sanitized.

1. **Bit-exact over random steps** (default 10^6 node ticks): tests/helpers/c_twin.py's
   NodeTwin runs the model's node and the C node side by side on RandomBench's
   traffic (frames with every fault the node checks for, lost and doubled
   feedback, foreign ids, excitation, commits of valid and invalid sets,
   overruns, timing figures), in chunks of ``--chunk`` ticks, each with a new
   seed, a random parameter set and fault rate; after every tick every frame
   sent, the node's state and counters, the learning ILC's stored trial and the
   calibration status block must be equal.  The first difference stops the run.
2. **Every shipped scenario under ASan/UBSan**: each golden case (tests/golden)
   runs in lock-step with the Python firmware, and its trace is replayed into
   the C firmware alone built with ``-fsanitize=address,undefined`` (every
   report fatal): no report, and every frame equal (host/bench/replay.py).

Prints the figures, the wall time and the load average; ``--json FILE`` writes them.

    python benchmarks/firmware_c.py [--steps 1000000] [--chunk 2000] [--seed 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rich.progress import Progress  # noqa: E402

from host.base.jsonfile import write_json  # noqa: E402


def bit_exact(steps: int, chunk: int, seed: int) -> dict[str, object]:
    from firmware_model.node import REJECT_REASONS, STATE_NAMES
    from tests.helpers.c_twin import NodeTwin, RandomBench, random_valid_params

    master = random.Random(seed)
    done = 0
    chunks = 0
    seen: dict[str, int] = {f"rejected_{r}": 0 for r in REJECT_REASONS}
    seen.update({"safe_entries": 0, "commits_requested": 0, "commits_applied": 0,
                 "trial_updates": 0, "trials_frozen": 0, "timing_frames": 0})  # fmt: skip
    states = dict.fromkeys(STATE_NAMES, 0)
    laws = dict.fromkeys(range(5), 0)
    t0 = time.perf_counter()
    with Progress(transient=True) as bar:
        task = bar.add_task("C vs model, random ticks", total=steps)
        while done < steps:
            n = min(chunk, steps - done)
            chunk_seed = master.randrange(2**32)
            rng = random.Random(chunk_seed)
            fault = rng.choice([0.0, 0.01, 0.03, 0.1, 0.3])
            twin = NodeTwin(random_valid_params(rng), timing=rng.choice([None, False, True]))
            bench = RandomBench(rng, fault_rate=fault)
            try:
                for _ in range(n):
                    bench.run(twin, 1)
                    states[STATE_NAMES[twin.py.state]] += 1
                    if twin.py.state == 2:
                        laws[twin.py.active_controller] += 1
            except AssertionError as exc:
                return {
                    "steps": done + twin.ticks,
                    "identical": False,
                    "first_difference": f"chunk seed {chunk_seed}: {exc}",
                    "wall_s": time.perf_counter() - t0,
                }
            done += n
            chunks += 1
            node, status = twin.py, twin.py_cal.status_image()
            for r, count in zip(REJECT_REASONS, node.rejections, strict=True):
                seen[f"rejected_{r}"] += count
            seen["safe_entries"] += node.timeout_count
            seen["commits_applied"] += int.from_bytes(status[4:6], "little")
            seen["commits_requested"] += int.from_bytes(status[6:8], "little")
            seen["trial_updates"] += node.lilc.updates
            seen["trials_frozen"] += node.lilc.frozen
            seen["timing_frames"] += bench.timing_frames
            bar.update(task, completed=done)
    return {
        "steps": done,
        "chunks": chunks,
        "exercised": {
            **seen,
            "ticks_by_state": states,
            "run_ticks_by_controller": {str(k): v for k, v in laws.items()},
        },  # fmt: skip
        "identical": True,
        "first_difference": None,
        "wall_s": time.perf_counter() - t0,
    }


def sanitized_scenarios() -> list[dict[str, object]]:
    from firmware_c.toolchain import build_replay
    from host.bench.lockstep import BenchOptions, run
    from host.bench.replay import replay
    from host.scenarios.scenario import load
    from tests.golden.make_golden import CASES, case_name

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        harness = build_replay(Path(tmp) / "harness", sanitize=True)
        for scenario, controller in CASES:
            sc = load(scenario).replace(controller=controller)
            res = run(BenchOptions(scenario=sc, out_dir=Path(tmp) / case_name(scenario, controller),
                                   plots=False, epoch_s=0.0))  # fmt: skip
            assert res.trace_path is not None
            r = replay(res.trace_path, sc, harness, sanitized=True)
            out.append({"case": case_name(scenario, controller), **r.as_dict()})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000, help="random node ticks compared")
    ap.add_argument("--chunk", type=int, default=2000, help="ticks per random set-up")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-sanitize", action="store_true", help="skip the sanitizer replays")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    if a.steps < 0 or a.chunk < 1:
        print("error: --steps must be >= 0 and --chunk >= 1", file=sys.stderr)
        return 2
    from firmware_c import binding as firmware_c

    if not firmware_c.available():
        print(f"error: {firmware_c.unavailable_reason()}", file=sys.stderr)
        return 2
    exact = bit_exact(a.steps, a.chunk, a.seed)
    load = os.getloadavg()
    verdict = "every output equal" if exact["identical"] else f"DIFFER: {exact['first_difference']}"
    print(
        f"random node ticks, C firmware vs Python model: {exact['steps']:,} compared in "
        f"{exact['wall_s']:.0f} s: {verdict}  (load {load[0]:.2f})"
    )
    if exact["identical"]:
        print(f"  what the traffic exercised: {exact['exercised']}")
    scenarios = [] if a.no_sanitize else sanitized_scenarios()
    for s in scenarios:
        ok = s["identical"] and s["sanitizer_report"] is None
        print(
            f"  {s['case']:32s} {s['ticks']:5d} ticks {s['frames_compared']:5d} frames "
            f"{s['xcp_compared']:4d} XCP responses: "
            + ("identical, no sanitizer report" if ok else f"FAILED: {s['mismatch'] or ''} "
               f"{s['sanitizer_report'] or ''}")
        )  # fmt: skip
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if a.json:
        write_json(a.json, {"bit_exact": exact, "sanitized_scenarios": scenarios,
                            "load_average": list(load)})  # fmt: skip
    failed = not exact["identical"] or any(
        not s["identical"] or s["sanitizer_report"] for s in scenarios
    )
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
