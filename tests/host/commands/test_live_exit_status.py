"""``pneubench live --start``'s exit status is its first run's verdict's (docs/live.md)."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from tests.helpers.procutil import Procs, cli

FAILING = """name = "unreachable"
controller = "ilc"
duration_s = 2.0
payload = [[0.0, 10.0]]
[[reference]]
hold = 0.0
for_s = 0.5
[[reference]]
hold = 0.1
for_s = 1.5
[expect]
settle_within_m = 0.0000001
"""


@pytest.mark.slow
def test_live_start_exits_with_its_first_runs_verdict(tmp_path: Path) -> None:
    pytest.importorskip("bokeh")
    scenario = tmp_path / "unreachable.toml"
    scenario.write_text(FAILING)
    out = tmp_path / "out"
    procs = Procs()
    try:
        argv = ["live", "--port", "0", "--out", str(out), "--start", "--speed", "max",
                "--scenario", str(scenario)]  # fmt: skip
        p = procs.start("live", cli(*argv))
        p.wait_line(lambda ln: ln.startswith("live: "))
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and not any(
            ln.startswith("live: the run has ended") for ln in p.err_lines
        ):
            time.sleep(0.2)
        ended = [ln for ln in p.err_lines if ln.startswith("live: the run has ended")]
        assert ended == ["live: the run has ended (FAIL); the page stays up until Ctrl-C"], (
            p.describe()
        )
        verdict = json.loads(next(out.glob("*/metrics.json")).read_text())["verdict"]
        code = p.stop(signal.SIGINT, timeout=120.0)
    finally:
        procs.close()
    assert verdict == "FAIL"
    assert code == 1, p.describe()
