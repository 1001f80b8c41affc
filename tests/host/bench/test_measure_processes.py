"""``pneubench run --processes --measure``: the DAQ master as a process of its own, in real time.

Real processes on the wall clock on a shared machine: the tests assert what is
deterministic (the file, its variables and time base, the accounting of DTOs, the
truthful verdict), never timing figures.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import jsonschema
import pytest

from dbc import PERIOD_S
from host.analysis.measurement import Measurement
from host.analysis.results import SCHEMA_PATH
from tests.helpers.procutil import assert_verdict_or_bench_missed, cli

HANG_S = 180.0
SCHEMA = json.loads(SCHEMA_PATH.read_text())
pytestmark = [pytest.mark.slow, pytest.mark.processes, pytest.mark.realtime]


def _measured(out: Path, *firmware: str) -> tuple[subprocess.CompletedProcess[str], dict]:
    r = subprocess.run(
        cli("run", "--processes", "--duration", "4", "--out", str(out), "--quiet",
            "--startup-s", "15",  # six processes starting on a shared 2-core machine
            "--measure", "ilc_memory,pid_integrator,law_output,timing_p99_period", *firmware),
        capture_output=True, text=True, timeout=HANG_S,
    )  # fmt: skip
    if r.returncode == 2 and ("took longer than" in r.stderr or "did not start" in r.stderr):
        pytest.skip(f"the nodes could not start in time here: {r.stderr.strip()}")
    m = json.loads((out / "metrics.json").read_text())
    assert_verdict_or_bench_missed(r, m, allowed=("PASS", "FAIL"))  # truthful exit status
    return r, m


@pytest.mark.parametrize("firmware", [[], pytest.param(["--firmware", "c"], marks=pytest.mark.c)],
                         ids=["model", "c"])  # fmt: skip
def test_a_process_run_measures_the_firmware_into_mf4(tmp_path: Path, firmware: list[str]) -> None:
    out = tmp_path / "run"
    _, m = _measured(out, *firmware)
    jsonschema.validate(m, SCHEMA, cls=jsonschema.Draft202012Validator)
    meas = m["measurement"]
    names = ["ilc_memory_uv", "pid_integrator_uv", "law_output_uv", "timing_p99_period_us"]
    assert meas["variables"] == names
    # every DTO the firmware sent is accounted for: decoded, or reported lost
    assert meas["dtos_lost"] == max(meas["dtos_sent"] - meas["dtos_received"], 0)
    if meas["dtos_lost"] or any(lst["samples_missing"] for lst in meas["lists"]):
        assert m["clean"] is False and any(e["kind"] == "measurement_lost" for e in m["events"])
    back = Measurement.read_mf4(out / "measurements.mf4")
    control = next(g for g in back.groups if g.name == "ctrl10ms")
    assert control.t_s and all(-PERIOD_S <= t <= 4.0 + 0.5 for t in control.t_s)
    assert control.t_s == sorted(control.t_s)
    assert len(control.t_s) == meas["lists"][0]["samples"]
    assert (out / "measurements.png").exists()
    assert m["nodes"]["measure"]["stopped_by"] == "end"
