"""``pneubench export``: any trace's decoded signals as CSV, .mat and Parquet columns."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from host.analysis.metrics import decode
from host.analysis.trace import read
from host.bench.lockstep import BenchOptions, run
from host.commands.cli import main
from host.scenarios.scenario import load

COLUMNS = ["t_s", "setpoint_m", "position_m", "valve_v", "pressure_a_pa", "pressure_b_pa",
           "state", "fault_flags", "tracking_error_m", "payload_kg"]  # fmt: skip


@pytest.fixture(scope="module")
def trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export")
    sc = load("paper-tracking", duration_s=1.5)
    return run(BenchOptions(scenario=sc, out_dir=out, plots=False, trace_name="t.asc")).trace_path


def _csv(path: Path) -> dict[str, list[str]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [r[k] for r in rows] for k in rows[0]}


def test_csv_has_the_decoded_signals_on_the_tick_grid(trace: Path, tmp_path: Path) -> None:
    assert main(["export", str(trace), str(tmp_path / "run.csv")]) == 0
    got = _csv(tmp_path / "run.csv")
    assert list(got) == [*COLUMNS, "state_name"]
    s = decode(read(trace))
    assert len(got["t_s"]) == len(s.t_s) == 150
    np.testing.assert_allclose([float(x) for x in got["position_m"]], s.position_m, atol=1e-9)
    np.testing.assert_allclose([float(x) for x in got["valve_v"]], s.valve_v, atol=1e-9)
    assert got["state_name"][-1] == "RUN" and float(got["pressure_a_pa"][0]) == 1e5
    assert all(len(x.partition(".")[2]) <= 6 for x in got["position_m"])  # 1 um resolution


def test_mat_and_parquet_hold_the_same_columns_with_their_units(
    trace: Path, tmp_path: Path
) -> None:
    from scipy.io import loadmat

    pq = pytest.importorskip("pyarrow.parquet", reason="pyarrow: the parquet extra")
    mat, par, text = tmp_path / "run.mat", tmp_path / "run.parquet", tmp_path / "run.csv"
    assert main(["export", str(trace), str(mat), str(par), str(text)]) == 0
    m = loadmat(mat)
    table = pq.read_table(par)
    ref = _csv(text)
    for name in COLUMNS:
        want = [float(x) if x else math.nan for x in ref[name]]
        np.testing.assert_array_equal(m[name][:, 0], want)
        np.testing.assert_array_equal(table.column(name).to_numpy(zero_copy_only=False), want)
    assert str(m["units"]["position_m"][0, 0][0]) == "m"
    assert table.schema.field("pressure_b_pa").metadata[b"unit"] == b"Pa"
    assert any("SAFE" in str(x[0]) for x in m["state_names"][:, 0])


def test_a_format_export_does_not_write_is_refused_before_reading(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert main(["export", str(tmp_path / "missing.blf"), str(tmp_path / "x.xlsx")]) == 2
    assert "export writes .csv, .mat, .parquet" in capsys.readouterr().err
