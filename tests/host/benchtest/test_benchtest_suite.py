"""The shipped suite of the firmware's requirements: it passes on the model, the C build and a
firmware in its own process; a firmware with a defect fails the requirement that covers it,
and only that one; under a CPU hog a real-time run never blames the firmware for the bench."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers.procutil import cli

HELPERS = Path(__file__).resolve().parents[2] / "helpers"


def run_suite(bench: str, out: Path, *extra: str, timeout_s: float = 1800) -> dict:
    """``pneubench test --bench BENCH -n 2``: its exit status and results.json."""
    res = subprocess.run(
        cli("test", "--bench", bench, "-n", "2", "-q", "--bench-out", str(out), *extra),
        capture_output=True, text=True, timeout=timeout_s,
    )  # fmt: skip
    data = json.loads((out / "results.json").read_text())
    data["returncode"] = res.returncode
    data["output"] = res.stdout + res.stderr
    return data


def _all(data: dict, verdict: str) -> bool:
    return all(v == verdict for v in data["requirements"].values())


@pytest.mark.slow
@pytest.mark.parametrize(
    "bench",
    [
        "model",
        pytest.param("c", marks=pytest.mark.c),
        pytest.param("process", marks=pytest.mark.processes),
    ],
)
def test_the_shipped_suite_passes_on_every_shipped_bench(tmp_path: Path, bench: str) -> None:
    if bench == "c":
        from tests.helpers.c_twin import need_c

        need_c()
    data = run_suite(bench, tmp_path / "out", "--no-bench-report")
    assert data["returncode"] == 0, data["output"]
    assert _all(data, "PASS"), data["requirements"]
    assert len(data["tests"]) >= 35 and {t["verdict"] for t in data["tests"]} == {"PASS"}


def _defect_bench(tmp_path: Path, node: str) -> str:
    path = tmp_path / f"{node}.toml"
    path.write_text(
        f'name = "{node}"\n[device]\nfirmware = "model"\nnode = "{HELPERS / "defects.py"}:{node}"\n'
    )
    return str(path)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("node", "requirement"),
    [("SlowSafeNode", "FW-SAFE-01"), ("NoCrcNode", "FW-E2E-01")],
    ids=["safe-timeout-10x", "crc-check-disabled"],
)
def test_a_firmware_with_a_defect_fails_the_requirement_that_covers_it(
    tmp_path: Path, node: str, requirement: str
) -> None:
    data = run_suite(_defect_bench(tmp_path, node), tmp_path / "out")
    assert data["returncode"] == 1, data["output"]  # FAIL: the device's, not the bench's
    failed = {rid for rid, v in data["requirements"].items() if v != "PASS"}
    assert failed == {requirement}, data["requirements"]
    assert re.search(rf"^{requirement}\s+FAIL\s", data["output"], re.M)  # the summary says so
    html = (tmp_path / "out" / "report.html").read_text()
    assert f"<b>{requirement}</b>" in html


@pytest.fixture
def cpu_hog() -> Iterator[None]:
    """Two processes that keep a core each busy for the test's length, and stop by themselves
    when the test's process is gone (a killed pytest left them spinning)."""
    spin = "import os\nparent = os.getppid()\nwhile os.getppid() == parent: pass"
    hogs = [subprocess.Popen([sys.executable, "-c", spin]) for _ in range(2)]
    try:
        yield
    finally:
        for h in hogs:
            h.kill()
            h.wait()


@pytest.mark.slow
@pytest.mark.realtime
def test_under_a_cpu_hog_a_real_time_run_never_fails_the_firmware(
    tmp_path: Path, cpu_hog: None
) -> None:
    bench = tmp_path / "realtime.toml"
    bench.write_text('name = "model-realtime"\n[device]\nfirmware = "model"\n'
                     '[clock]\nmode = "realtime"\n')  # fmt: skip
    data = run_suite(str(bench), tmp_path / "out", "--no-bench-report", timeout_s=3600)
    verdicts = {t["nodeid"]: t["verdict"] for t in data["tests"]}
    assert len(verdicts) >= 35
    assert set(verdicts.values()) <= {"PASS", "INCONCLUSIVE"}, data["output"]
    assert data["returncode"] in (0, 3)  # PASS, or INCONCLUSIVE with the bench's reasons
