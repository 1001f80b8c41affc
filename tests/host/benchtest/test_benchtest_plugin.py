"""The pytest plugin: verdicts onto pytest's outcomes, requirements as markers, reports a CI
and a person can use (JUnit XML in a standard parser, one self-contained HTML file)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

TESTS = """
import pytest
from host.analysis.verdict import Check, Verdict

@pytest.mark.requirement("REQ-1")
def test_passes(bench):
    bench.start()
    bench.expect_band("RodPosition", -0.001, 0.2, for_s=0.1)

@pytest.mark.requirement("REQ-2")
def test_fails(bench):
    bench.start()
    bench.expect("NodeState", "==", "SAFE", within=0.02)

@pytest.mark.requirement("REQ-3")
def test_errors(bench):
    bench.expect("NodeStat", "==", "RUN", within=0.1)

@pytest.mark.requirement("REQ-4")
def test_inconclusive(bench):
    bench.start()
    bench.record(Check("held the clock", Verdict.INCONCLUSIVE, "a stand-in for a late bench"),
                 None, bench.now)

@pytest.mark.requirement("REQ-1", "REQ-9")
def test_plain_assert(bench):
    bench.start()
    assert bench.latest("NodeState") == 2
"""
REQUIREMENTS = """
[[requirement]]
id = "REQ-1"
title = "passes"
tags = ["good"]
[[requirement]]
id = "REQ-2"
title = "fails"
[[requirement]]
id = "REQ-3"
title = "errors"
[[requirement]]
id = "REQ-4"
title = "inconclusive"
[[requirement]]
id = "REQ-5"
title = "nobody tests me"
"""


@pytest.fixture
def suite(pytester: pytest.Pytester) -> pytest.Pytester:
    pytester.makepyfile(test_reqs=TESTS)
    pytester.makefile(".toml", requirements=REQUIREMENTS)
    return pytester


def _run(p: pytest.Pytester, *args: str) -> pytest.RunResult:
    return p.runpytest_subprocess(
        "--requirements", "requirements.toml", "--bench-out", "out", "-p", "no:cacheprovider",
        *args,
    )  # fmt: skip


@pytest.mark.slow
def test_each_verdict_maps_onto_a_pytest_outcome_and_a_junit_property(
    suite: pytest.Pytester,
) -> None:
    junitparser = pytest.importorskip("junitparser")
    res = _run(suite, "--junitxml=out.xml", "-rA")
    res.assert_outcomes(passed=2, failed=1, errors=1)  # an ERROR in the call: pytest's error
    out = res.stdout.str()
    assert "1 inconclusive" in out.splitlines()[-1]  # a skip of its own kind, never a pass
    assert re.search(r"INCONCLUSIVE.*held the clock: a stand-in for a late bench", out)
    assert "session verdict: ERROR" in out
    xml = junitparser.JUnitXml.fromfile(str(suite.path / "out.xml"))
    props: dict[str, dict[str, list[str]]] = {}
    for case in (c for s in xml for c in s):
        got: dict[str, list[str]] = {}
        for block in case.iterchildren(junitparser.Properties):
            for prop in block:
                got.setdefault(prop.name, []).append(prop.value)
        props[case.name] = got
    assert props["test_passes"]["verdict"] == ["PASS"]
    assert props["test_passes"]["requirement"] == ["REQ-1"]
    assert props["test_fails"]["verdict"] == ["FAIL"]
    assert props["test_fails"]["check.2.verdict"] == ["FAIL"]
    assert props["test_fails"]["check.2.limit"] == ["<= 0.02"]
    assert props["test_fails"]["check.2.unit"] == ["s"]
    assert props["test_errors"]["verdict"] == ["ERROR"]
    assert props["test_inconclusive"]["verdict"] == ["INCONCLUSIVE"]
    assert props["test_plain_assert"]["requirement"] == ["REQ-1", "REQ-9"]
    assert props["test_passes"]["check.1.measured"] == ["0.01"]
    trace = Path(props["test_fails"]["trace"][0])
    assert trace.is_file() and trace.stat().st_size > 0  # every test keeps its trace


@pytest.mark.slow
def test_the_summary_tells_uncovered_requirements_and_unknown_ids(suite: pytest.Pytester) -> None:
    _run(suite, "-n", "2")  # through xdist: the workers' verdicts reach the controller
    data = json.loads((suite.path / "out" / "results.json").read_text())
    assert data["requirements"] == {
        "REQ-1": "PASS", "REQ-2": "FAIL", "REQ-3": "ERROR", "REQ-4": "INCONCLUSIVE",
        "REQ-5": "UNCOVERED", "REQ-9": "PASS",
    }  # fmt: skip
    assert data["unknown_requirements"] == ["REQ-9"]
    html = (suite.path / "out" / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3  # the plots are in the file
    assert not re.search(r'(src|href)="(https?:)?//', html)  # nothing fetched: works offline
    assert "no test covers it" in html


@pytest.mark.slow
def test_tests_are_selected_by_requirement_or_tag(suite: pytest.Pytester) -> None:
    _run(suite, "--req", "REQ-2").assert_outcomes(failed=1, deselected=4)
    _run(suite, "--req-tag", "good").assert_outcomes(passed=2, deselected=3)
    res = _run(suite, "--req", "REQ-[12]")
    res.assert_outcomes(passed=2, failed=1, deselected=2)
    data = json.loads((suite.path / "out" / "results.json").read_text())
    assert data["requirements"]["REQ-3"] == "NOT RUN"  # covered, not selected
    assert data["requirements"]["REQ-5"] == "UNCOVERED"


@pytest.mark.slow
def test_inconclusive_can_fail_a_strict_ci(suite: pytest.Pytester) -> None:
    res = _run(suite, "--req", "REQ-4", "--inconclusive", "fail")
    res.assert_outcomes(failed=1)


@pytest.mark.slow
def test_a_bench_file_that_cannot_be_used_stops_pytest_in_one_line(
    suite: pytest.Pytester,
) -> None:
    suite.makefile(".toml", bad='[device]\nfirmware = "modle"\n')
    res = _run(suite, "--bench", "bad.toml")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    assert "bad.toml: [device].firmware: one of model, c, process, external" in res.stderr.str()


def _pneubench(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "host", "test", *args, "-p", "no:cacheprovider", "-q"],
        cwd=cwd, capture_output=True, text=True, timeout=600,
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize(
    ("req", "status"), [("REQ-1", 0), ("REQ-2", 1), ("REQ-3", 2), ("REQ-4", 3)]
)
def test_pneubench_test_exits_with_the_worst_verdict(
    suite: pytest.Pytester, req: str, status: int
) -> None:
    res = _pneubench(str(suite.path), "--requirements", "requirements.toml", "--req", req,
                     cwd=suite.path)  # fmt: skip
    assert res.returncode == status, res.stdout[-2000:] + res.stderr[-2000:]


@pytest.mark.slow
def test_init_copies_the_suite_and_refuses_a_folder_in_use(tmp_path: Path) -> None:
    res = _pneubench("--init", str(tmp_path / "fw"), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    names = {p.relative_to(tmp_path / "fw").as_posix() for p in (tmp_path / "fw").rglob("*")}
    want = {"pytest.ini", "requirements.toml", "conftest.py", "test_safe.py", "benches/c.toml",
            "benches/model.toml", "benches/process.toml", "benches/external.toml"}  # fmt: skip
    assert want <= names
    assert "bench_file = benches/model.toml" in (tmp_path / "fw" / "pytest.ini").read_text()
    again = _pneubench("--init", str(tmp_path / "fw"), cwd=tmp_path)
    assert again.returncode == 2
    assert (
        again.stderr.strip()
        == f"error: --init {tmp_path / 'fw'}: exists and is not an empty folder; nothing copied"
    )


@pytest.mark.slow
@pytest.mark.browser
def test_the_html_report_shows_the_verdicts_and_plots_in_a_browser(
    suite: pytest.Pytester, tmp_path: Path
) -> None:
    from tests.helpers.browser import screenshot

    _run(suite)
    png = screenshot(suite.path / "out" / "report.html", tmp_path)
    from PIL import Image

    im = Image.open(png).convert("RGB")
    colours = {c for _, c in im.getcolors(maxcolors=1 << 20)}
    for name, rgb in {"PASS": (0x1A, 0x7F, 0x37), "FAIL": (0xCF, 0x22, 0x2E)}.items():
        assert rgb in colours, f"no {name} badge on the page"
    plot_blue = (0x1F, 0x77, 0xB4)  # matplotlib's first line colour: a plot is drawn
    assert any(sum(abs(a - b) for a, b in zip(c, plot_blue, strict=True)) < 30 for c in colours)
