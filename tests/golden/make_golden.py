"""Record the golden traces and metrics of the shipped scenarios (run once, before a refactor).

``python tests/golden/make_golden.py`` rewrites ``tests/golden/golden.json``: for each
case, the SHA-256 of its lock-step BLF trace and the deterministic part of its
metrics, from the reference path (:data:`PATHS`).  ``tests/golden/test_golden.py`` runs the
same cases on both paths and compares.  Rewrite the file only for a change that is meant
to change the trace, and say why in the commit.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

CASES = (
    ("paper-tracking", "ilc"),
    ("paper-tracking", "pid"),
    ("paper-disturbance", "ilc"),
    ("paper-disturbance", "pid"),
    ("repetitive-cycle", "learning_ilc"),
    ("fast-cycle", "learning_ilc"),
    (str(ROOT / "tests" / "golden" / "gain-change.toml"), "ilc"),
)
"""(scenario, controller): every shipped scenario, and one with XCP pushes in its trace."""

METRIC_KEYS = (
    "sim_time_s",
    "rise_time_s",
    "overshoot_pct",
    "settling_time_s",
    "ise_m2s",
    "max_abs_error_m",
    "within_2mm",
    "steps",
    "trials",
    "frames_logged",
    "frames_lost",
    "ticks_missing",
)
"""The metrics that the trace alone determines (wall time and node naming excluded)."""


PATHS = ("reference", "fast", "kernel")
"""The reference path: the pure-Python plant on python-can's ``virtual`` bus (what the
bench was before it was made fast); the fast path: the bench's default (compiled plant,
zero-copy ``inprocess`` bus); the kernel: the many-run engine, no bus (its C firmware)."""


def run_case(
    scenario: str, controller: str, out: Path, path: str = "reference", firmware: str = "python"
) -> tuple[str, dict]:
    """(SHA-256 of the trace, the metrics of METRIC_KEYS) of a case on a path.

    ``path``: "reference", "fast" (the bus path's two) or "kernel" (the compiled loop,
    host.bench.kernel, which runs the C firmware).
    """
    from host.bench import kernel
    from host.bench.lockstep import BenchOptions, reference_path, run
    from host.scenarios.scenario import load

    sc = load(scenario).replace(controller=controller)
    opts = BenchOptions(scenario=sc, out_dir=out, plots=False, plant="compiled", firmware=firmware)
    if path == "kernel":
        res = kernel.run(opts)
    else:
        res = run(reference_path(opts) if path == "reference" else opts)
    assert res.trace_path is not None
    digest = hashlib.sha256(res.trace_path.read_bytes()).hexdigest()
    return digest, {k: res.metrics[k] for k in METRIC_KEYS}


def case_name(scenario: str, controller: str) -> str:
    return f"{Path(scenario).stem}-{controller}"


def main() -> None:
    golden = {}
    with tempfile.TemporaryDirectory() as tmp:
        for scenario, controller in CASES:
            name = case_name(scenario, controller)
            digest, metrics = run_case(scenario, controller, Path(tmp) / name)
            golden[name] = {"trace_sha256": digest, "metrics": metrics}
            print(name, digest)
    (ROOT / "tests" / "golden" / "golden.json").write_text(json.dumps(golden, indent=1) + "\n")


if __name__ == "__main__":
    main()
