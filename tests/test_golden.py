"""Refactors keep the bench's output: traces byte-identical, metrics equal to the recorded ones.

``tests/golden/golden.json`` was recorded by ``tests/golden/make_golden.py`` before the
change it guards; a change meant to alter traces rewrites it and says why.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

GOLDEN_DIR = Path(__file__).parent / "golden"
sys.path.insert(0, str(GOLDEN_DIR))

from make_golden import CASES, case_name, run_case  # noqa: E402

GOLDEN = json.loads((GOLDEN_DIR / "golden.json").read_text())


@pytest.mark.parametrize(("scenario", "controller"), CASES, ids=[case_name(s, c) for s, c in CASES])
def test_trace_and_metrics_unchanged(tmp_path: Path, scenario: str, controller: str) -> None:
    digest, metrics = run_case(scenario, controller, tmp_path)
    want = GOLDEN[case_name(scenario, controller)]
    assert metrics == want["metrics"]
    assert digest == want["trace_sha256"]
