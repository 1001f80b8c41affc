"""The first line a person reads and the exit status a CI reads agree, for every command
that judges; the shipped scenarios tell the truth about each shipped controller."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from host.analysis.verdict import Verdict, exit_status
from host.bench.lockstep import BenchOptions, simulate
from host.commands.cli import main
from host.scenarios.scenario import load

pytestmark = pytest.mark.slow

SHIPPED = [
    ("paper-tracking", "ilc", "PASS"),
    ("paper-tracking", "pid", "FAIL"),  # the paper's PID: 3 of 4 steps not held in +-2 mm
    ("paper-disturbance", "ilc", "PASS"),
    ("paper-disturbance", "pid", "FAIL"),  # not back within 2 mm 1 s after a payload step
    ("repetitive-cycle", "learning_ilc", "PASS"),
    ("fast-cycle", "learning_ilc", "PASS"),
]


@pytest.mark.parametrize(("scenario", "controller", "verdict"), SHIPPED)
def test_each_shipped_scenario_declares_what_tells_the_truth(
    scenario: str, controller: str, verdict: str
) -> None:
    sc = load(scenario).replace(controller=controller)
    assert sc.expect.declared and sc.expect.clean
    m = simulate(BenchOptions(scenario=sc, out_dir=Path("unused"), trace_name=None)).metrics
    assert m["verdict"] == verdict, m["judgement"]


def test_run_prints_the_verdict_first_and_exits_with_it(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    rc = main(["run", "--controller", "pid", "--out", str(tmp_path), "--no-plots"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith("FAIL: within +-2 mm after every step: 3 of 4 steps not held")
    assert rc == exit_status(Verdict.FAIL) == 1
    assert json.loads((tmp_path / "metrics.json").read_text())["verdict"] == "FAIL"


def test_undeclared_observations_are_notes_not_fail(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    """paper-disturbance does not declare +-2 mm at every tick: its 8 mm peak is a note."""
    rc = main(["run", "--scenario", "paper-disturbance", "--out", str(tmp_path), "--no-plots"])
    out = capsys.readouterr().out
    assert rc == 0 and out.splitlines()[1].startswith("PASS")
    words = " ".join(out.split())  # the console wraps long lines at 100 columns
    assert "note, not judged: |error| <= 2 mm at every tick" in words and "8.12 mm" in words


def test_report_judges_by_the_trace_s_scenario_or_describes(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert main(["run", "--controller", "pid", "--out", str(tmp_path / "r"), "--quiet",
                 "--no-plots"]) == 1  # fmt: skip
    trace = str(tmp_path / "r" / "trace.blf")
    capsys.readouterr()
    assert main(["report", trace, "--out", str(tmp_path / "a"), "--no-plots"]) == 1
    assert capsys.readouterr().out.splitlines()[1].startswith("FAIL")
    assert main(["report", trace, "--out", str(tmp_path / "b"), "--describe", "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[1] == "described, not judged (report --describe)"
    assert "note, not judged: within +-2 mm after every step: no" in " ".join(out.split())
    m = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert m["verdict"] is None and m["judgement"]["checks"] == []


def test_learn_gives_one_verdict_on_the_learning_goals(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    rc = main(["learn", "--scenario", "fast-cycle", "--trials", "4", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    head = [ln for ln in out.splitlines() if ln.split(":")[0] in {v.name for v in Verdict}]
    assert len(head) == 1  # no FAIL line and a "goals met" line in one run
    # 4 trials: the growth goals need more than 20, so they are not evaluated: INCONCLUSIVE
    assert head[0].startswith("INCONCLUSIVE") and rc == 3
    assert "note, not judged: trial 0 (before any learning)" in " ".join(out.split())
    learn = json.loads((tmp_path / "learn.json").read_text())
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert learn["verdict"] == metrics["verdict"] == "INCONCLUSIVE"
