"""Trace files: every supported format round-trips the frames the metrics need."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import dbc
from host.trace import Record, TraceError, check_trace_path, open_writer, read, to_message

RECORDS = [
    Record(round(k * 0.01, 2), cid, bytes([k & 0xFF, k & 0x0F, 1, 2, 3, 4, 5, 6][:n]))
    for k in range(50)
    for cid, n in ((dbc.SETPOINT_ID, 8), (dbc.PLANT_FEEDBACK_ID, 8), (dbc.VALVE_COMMAND_ID, 4))
]


def _write(path: Path) -> None:
    writer = open_writer(path)
    try:
        for rec in RECORDS:
            writer.on_message_received(to_message(rec))
    finally:
        writer.stop()


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".csv"])
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"trace{suffix}"
    _write(path)
    back = read(path)
    assert [(r.can_id, r.data) for r in back] == [(r.can_id, r.data) for r in RECORDS]
    t0 = back[0].t_s
    assert [round(r.t_s - t0, 4) for r in back] == [r.t_s for r in RECORDS]


def test_candump_log_decodes_with_cantools_cli(tmp_path: Path) -> None:
    path = tmp_path / "trace.log"
    _write(path)
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(dbc.DBC_PATH)],
        input=path.read_text(),
        capture_output=True,
        text=True,
        check=True,
    )
    assert proc.stdout.count("PLANT_FEEDBACK(") == 50
    assert "RodPosition:" in proc.stdout


def test_unsupported_suffix_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(TraceError, match="unsupported trace format '.txt'"):
        check_trace_path(tmp_path / "trace.txt")


def test_missing_and_corrupt_files_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(TraceError, match="no such trace file"):
        read(tmp_path / "nope.blf")
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"this is not a BLF file at all" * 10)
    with pytest.raises(TraceError, match="cannot read trace"):
        read(bad)
