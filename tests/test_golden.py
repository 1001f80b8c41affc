"""The bench's output is the recorded one, on the fast path and on the reference path alike.

``tests/golden/golden.json`` was recorded by ``tests/golden/make_golden.py`` on the
reference path (the pure-Python plant on python-can's ``virtual`` bus); a change meant to
alter traces rewrites it and says why.  Each case runs both paths: their traces are
byte-identical and their metrics equal, to each other and to the recorded ones.  The C
firmware (``--firmware c``, firmware_c/) on the fast path gives the same bytes: the recorded
traces are the Python model's, so this is the C and the model compared over every shipped
scenario, XCP gain pushes included.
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


@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "controller"), CASES, ids=[case_name(s, c) for s, c in CASES])
def test_fast_and_reference_paths_give_the_recorded_trace_and_metrics(
    tmp_path: Path, scenario: str, controller: str
) -> None:
    want = GOLDEN[case_name(scenario, controller)]
    fast = run_case(scenario, controller, tmp_path / "fast", "fast")
    reference = run_case(scenario, controller, tmp_path / "reference", "reference")
    assert fast == reference
    assert fast[1] == want["metrics"]
    assert fast[0] == want["trace_sha256"]


@pytest.mark.c
@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "controller"), CASES, ids=[case_name(s, c) for s, c in CASES])
def test_the_c_firmware_gives_the_recorded_trace_byte_for_byte(
    tmp_path: Path, scenario: str, controller: str
) -> None:
    from helpers.c_twin import need_c

    need_c()
    want = GOLDEN[case_name(scenario, controller)]
    digest, metrics = run_case(scenario, controller, tmp_path / "c", "fast", firmware="c")
    assert digest == want["trace_sha256"]
    assert metrics == want["metrics"]
