"""``pneubench compare``: the tables are each run's own metrics.json, beside the paper's."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from firmware_model.params import Params
from host.analysis.summary import PAPER_TABLE2, PAPER_TABLE3_ISE
from host.analysis.verdict import Verdict, exit_status
from host.commands.cli import main
from host.gains.files import save
from host.gains.units import resolve, to_raw


@pytest.fixture(scope="module")
def compared(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("compare")
    tuned = out / "it2-tuned.json"
    raw = Params().as_dict()
    raw["it2_k1_q16"] = to_raw(resolve("it2_k1"), 40)
    save(tuned, Params(**raw))
    argv = ["compare", "--controllers", "ilc,it2_fuzzy", "--include-tuned", str(tuned),
            "--duration", "2", "--out", str(out), "--quiet"]  # fmt: skip
    rc = main(argv)
    doc = json.loads((out / "compare.json").read_text())
    worst = max((Verdict.parse(r["verdict"]) for r in doc["runs"]), default=Verdict.PASS)
    assert rc == exit_status(worst)  # the comparison's verdict: the worst row's
    return out, doc


@pytest.mark.slow
def test_every_entry_runs_both_paper_scenarios(compared: tuple[Path, dict]) -> None:
    _, doc = compared
    labels = [e["label"] for e in doc["entries"]]
    assert labels == ["ilc", "it2_fuzzy", "it2_fuzzy (it2-tuned)"]
    assert sorted((r["scenario"], r["label"]) for r in doc["runs"]) == sorted(
        (s, lab) for s in ("paper-tracking", "paper-disturbance") for lab in labels
    )


def test_tables_match_each_runs_metrics_json(compared: tuple[Path, dict]) -> None:
    _, doc = compared
    by = {(r["scenario"], r["label"]): r for r in doc["runs"]}
    for row in doc["table2"]:
        m = json.loads(Path(by["paper-tracking", row["label"]]["metrics_path"]).read_text())
        for key in ("rise_time_s", "overshoot_pct", "settling_time_s", "ise_m2s"):
            assert row[key] == m[key], (row["label"], key)
    for row in doc["table3"]:
        m = json.loads(Path(by["paper-disturbance", row["label"]]["metrics_path"]).read_text())
        assert row["ise_m2s"] == m["ise_m2s"] and row["max_abs_error_m"] == m["max_abs_error_m"]


def test_paper_values_sit_beside_the_defaults_only(compared: tuple[Path, dict]) -> None:
    _, doc = compared
    t2 = {r["label"]: r for r in doc["table2"]}
    assert t2["ilc"]["paper"]["overshoot_pct"] == PAPER_TABLE2["ilc"][1]
    assert t2["it2_fuzzy (it2-tuned)"]["paper"] is None
    t3 = {r["label"]: r for r in doc["table3"]}
    assert t3["it2_fuzzy"]["paper_ise_m2s"] == PAPER_TABLE3_ISE["it2_fuzzy"]
    assert doc["table3_ordering"] is None  # only two of the paper's four controllers ran


def test_the_tuned_gains_were_the_ones_run(compared: tuple[Path, dict]) -> None:
    out, doc = compared
    tuned = next(r for r in doc["runs"] if r["tuned_from"] and r["scenario"] == "paper-tracking")
    default = next(
        r for r in doc["runs"] if r["label"] == "it2_fuzzy" and r["scenario"] == "paper-tracking"
    )
    assert tuned["ise_m2s"] < default["ise_m2s"]  # a stiffer K1 closes more of the gap
    assert all(r["clean"] for r in doc["runs"])
    for name in ("compare_tracking.png", "compare_disturbance.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


def test_a_tuned_set_the_firmware_refuses_is_an_error(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    raw = Params().as_dict()
    raw["ilc_m0_q16"] = to_raw(resolve("ilc_m0"), 100)  # beyond the 60 V/m saturation bound
    save(tmp_path / "bad.json", Params(**raw))
    argv = ["compare", "--include-tuned", f"{tmp_path / 'bad.json'}:ilc", "--controllers", "",
            "--duration", "1", "--out", str(tmp_path / "o"), "--quiet"]  # fmt: skip
    assert main(argv) == 2
    assert "saturation bound" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before anything ran


def test_unknown_controller_is_an_error(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert main(["compare", "--controllers", "ilc,nope", "--out", str(tmp_path), "--quiet"]) == 2
    assert "unknown nope" in capsys.readouterr().err


def test_each_row_has_its_verdict_and_says_when_a_law_does_not_track(
    compared: tuple[Path, dict], capsys
) -> None:  # noqa: ANN001
    """IT2 at the paper's gains ends tens of mm from the setpoints: its row says so, and no
    row says "ok" for it."""
    from rich.console import Console

    from host.studies.compare import print_tables

    _, doc = compared
    it2 = next(r for r in doc["runs"] if r["scenario"] == "paper-tracking" and r["label"] ==
               "it2_fuzzy")  # fmt: skip
    assert it2["verdict"] == "FAIL" and it2["tracks"].startswith("does not track")
    ilc = next(r for r in doc["runs"] if r["scenario"] == "paper-tracking" and r["label"] == "ilc")
    assert ilc["tracks"] is None
    print_tables(doc, Console(width=80, force_terminal=False))
    out = capsys.readouterr().out
    assert all(len(line) <= 80 for line in out.splitlines())
    assert "paper-tracking, it2_fuzzy: does not track" in " ".join(out.split())
