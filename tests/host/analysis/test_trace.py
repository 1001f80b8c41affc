"""Trace files: every supported format round-trips the frames the metrics need."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from host.analysis.trace import (
    BLF_CONTAINER_BYTES,
    BlfRecordWriter,
    Record,
    TraceError,
    check_trace_path,
    open_record_writer,
    open_writer,
    read,
    to_message,
)
from tests.helpers.hyp import heavy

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


@pytest.mark.slow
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
    with pytest.raises(TraceError, match="that python-can can read"):
        read(bad)


# ---------------------------------------------------------------- the recorder's BLF writer
records = st.lists(
    st.tuples(
        st.floats(0.0, 0.02, allow_nan=False),  # time step to the next frame (s)
        st.one_of(st.integers(0, 0x7FF), st.integers(0x800, 0x1FFFFFFF)),
        st.binary(min_size=0, max_size=8),
        st.booleans(),  # is_rx
    ),
    min_size=1,
    max_size=400,  # up to ~5 containers
)


@heavy
@given(records, st.floats(0.0, 2e9, allow_nan=False))
def test_blf_record_writer_writes_python_cans_bytes(tmp_path_factory, frames, t0) -> None:
    tmp = tmp_path_factory.mktemp("blf")
    ours, theirs = BlfRecordWriter(tmp / "ours.blf"), open_writer(tmp / "theirs.blf")
    t = t0
    for dt, can_id, data, is_rx in frames:
        t += dt
        rec = Record(t, can_id, data)
        ours.write(rec, is_rx)
        theirs.on_message_received(to_message(rec, is_rx=is_rx))
    ours.stop()
    theirs.stop()
    assert (tmp / "ours.blf").read_bytes() == (tmp / "theirs.blf").read_bytes()


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_record_writer_round_trips_every_format(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"trace{suffix}"
    writer = open_record_writer(path)
    for rec in RECORDS:
        writer.write(rec)
    writer.stop()
    assert [(r.can_id, r.data) for r in read(path)] == [(r.can_id, r.data) for r in RECORDS]


class _FailingFile:
    """A file that takes the header and then refuses every write (a full disk)."""

    def __init__(self, file) -> None:  # noqa: ANN001
        self._file = file
        self.closed = False

    def write(self, data: bytes) -> int:
        raise OSError(28, "No space left on device")

    def close(self) -> None:
        self.closed = True
        self._file.close()

    def __getattr__(self, name: str):  # noqa: ANN204
        return getattr(self._file, name)


def test_a_write_error_is_raised_to_the_recorder(tmp_path: Path) -> None:
    writer = BlfRecordWriter(tmp_path / "full.blf")
    writer.file = _FailingFile(writer.file)
    with pytest.raises(OSError, match="No space left"):
        for k in range(100):  # the first full container is written at frame 86
            writer.write(Record(k * 0.01, 0x100, bytes(8)))


KILL_CHILD = """
import sys, time
from pathlib import Path
from host.analysis.trace import BlfRecordWriter, Record
w = BlfRecordWriter(Path(sys.argv[1]))
for k in range(int(sys.argv[2])):
    w.write(Record(k * 0.0025, 0x100 + k % 4, (k & 0xFFFF).to_bytes(2, "little") * 4))
print("written", flush=True)
time.sleep(60)
"""


@pytest.mark.slow
@pytest.mark.parametrize("n", [1000, 4321])
def test_sigkill_loses_at_most_the_container_being_filled(tmp_path: Path, n: int) -> None:
    path = tmp_path / "killed.blf"
    child = subprocess.Popen(
        [sys.executable, "-c", KILL_CHILD, str(path), str(n)],
        stdout=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "written"
    finally:
        child.kill()
        child.wait(30)
    kept = read(path)  # a cut BLF file reads: its header was never rewritten
    assert n - len(kept) <= BLF_CONTAINER_BYTES // 48 + 1  # 85 whole frames and one split
    assert [r.data for r in kept] == [
        (k & 0xFFFF).to_bytes(2, "little") * 4 for k in range(len(kept))
    ]
