"""A DAQ master SIGKILLed mid-run keeps its measurement: the journal, and what recovers it.

The measurement's MF4 is written at its end; every sample is also appended to a journal
as it is decoded (host/gains/journal.py).  These tests kill the master with SIGKILL in
the middle of a run and read every sample back up to the kill: the lock-step run (the
master in the run's own process) against an unkilled run of the same scenario, sample for
sample, and the ``pneubench measure`` node of a run across processes, contiguous up to
the kill.  The journal format's own edge cases (a line cut by the kill, garbage) are here
too.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from dbc import PERIOD_S
from firmware_model.measurements import MEAS_BY_NAME
from host.analysis.measurement import Measurement
from host.analysis.trace import read
from host.base.errors import InputError
from host.gains.journal import FLUSH_SAMPLES, JournalList, JournalWriter, read_journal
from tests.helpers.procutil import cli

NAMES = "law_output,pid_integrator,error"
KILL_AFTER_SAMPLES = 300
"""The lock-step run is killed once its journal holds this many samples (3 s of the run)."""
LOSS_S = 0.3
"""The most a kill may lose at the end: 0.2 s the master may lag (in lock-step) and 0.1 s a
sample may wait in the process before it is written."""
HANG_S = 180.0


def _run_argv(out: Path, *extra: str) -> list[str]:
    return cli("run", "--scenario", "paper-tracking", "--measure", NAMES, "--out", str(out),
               "--no-plots", "--quiet", "--epoch", "1800000000", *extra)  # fmt: skip


def _sample_lines(journal: Path) -> int:
    try:
        return max(journal.read_bytes().count(b"\n") - 1, 0)  # less the header
    except FileNotFoundError:
        return 0


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Measurement:
    """The same run, not killed: its MF4 (a lock-step measurement is deterministic)."""
    out = tmp_path_factory.mktemp("reference")
    subprocess.run(_run_argv(out), check=True, capture_output=True, timeout=HANG_S)
    assert not (out / "measurements.journal.jsonl").exists()  # gone once the MF4 is whole
    return Measurement.read_mf4(out / "measurements.mf4")


def _killed_run(out: Path) -> None:
    """A lock-step run SIGKILLed once its journal holds KILL_AFTER_SAMPLES samples."""
    journal = out / "measurements.journal.jsonl"
    proc = subprocess.Popen(_run_argv(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + HANG_S
        while _sample_lines(journal) < KILL_AFTER_SAMPLES:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "the journal did not grow"
            time.sleep(0.002)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "measurements.mf4").exists()  # the run never got to write it


@pytest.mark.slow
def test_a_killed_lockstep_run_keeps_every_sample_up_to_the_kill(
    tmp_path: Path, reference: Measurement
) -> None:
    out = tmp_path / "run"
    _killed_run(out)
    journal = out / "measurements.journal.jsonl"
    got = Measurement.from_journal(journal)
    assert got.recovered is not None and "killed" in got.recovered
    # every sample up to the kill, equal to the unkilled run's, times and values
    [g], [ref] = got.groups, reference.groups
    n = len(g.t_s)
    assert n >= KILL_AFTER_SAMPLES
    assert g.t_s == ref.t_s[:n] and g.clock_s == ref.clock_s[:n]
    assert [c.raw for c in g.channels] == [c.raw[:n] for c in ref.channels]
    assert [c.name for c in g.channels] == [c.name for c in ref.channels]
    assert got.calibration == reference.calibration
    # ... and it reaches to within LOSS_S of the last frame the killed run's trace holds
    trace = read(out / "trace.partial.blf")
    last_frame_s = trace[-1].t_s - 1_800_000_000.0
    assert g.t_s[-1] >= last_frame_s - LOSS_S, (g.t_s[-1], last_frame_s)

    # pneubench report recovers it into its --out: the MF4, and a measurement that says so
    report = tmp_path / "report"
    r = subprocess.run(
        cli("report", str(out / "trace.partial.blf"), "--out", str(report), "--no-plots",
            "--quiet"), capture_output=True, text=True, timeout=HANG_S,
    )  # fmt: skip
    assert r.returncode in (1, 3), r.stderr  # a cut measurement is never a clean run
    m = json.loads((report / "metrics.json").read_text())
    assert m["clean"] is False
    assert any("recovered from its journal" in p for p in m["measurement"]["problems"])
    assert any(e["kind"] == "measurement_lost" for e in m["events"])
    back = Measurement.read_mf4(report / "measurements.mf4")
    assert back.groups[0].t_s == g.t_s
    assert journal.exists()  # the report wrote elsewhere: the journal stays

    # pneubench measure --recover completes the MF4 beside it, and then the journal goes
    r = subprocess.run(cli("measure", "--recover", str(journal)), capture_output=True,
                       text=True, timeout=HANG_S)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert f"{n} samples" in r.stdout and "killed" in r.stdout
    back = Measurement.read_mf4(out / "measurements.mf4")
    assert [c.raw for c in back.groups[0].channels] == [c.raw for c in g.channels]
    assert not journal.exists()


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.realtime
def test_a_killed_measure_node_keeps_every_sample_up_to_the_kill(tmp_path: Path) -> None:
    out = tmp_path / "run"
    kill_at = 3.0
    r = subprocess.run(
        cli("run", "--processes", "--duration", "5", "--out", str(out), "--quiet", "--no-plots",
            "--startup-s", "15", "--measure", NAMES, "--kill", f"measure@{kill_at:g}"),
        capture_output=True, text=True, timeout=HANG_S,
    )  # fmt: skip
    if r.returncode == 2 and ("took longer than" in r.stderr or "did not start" in r.stderr):
        pytest.skip(f"the nodes could not start in time here: {r.stderr.strip()}")
    m = json.loads((out / "metrics.json").read_text())
    assert r.returncode != 0 and m["clean"] is False  # a killed node: never a clean run
    [kill] = m["kills"] if "kills" in m else [k for k in m["events"] if k["kind"] == "kill"]
    killed_at = kill["t_s"]
    assert any("recovered from its journal" in p for p in m["measurement"]["problems"])
    back = Measurement.read_mf4(out / "measurements.mf4")  # written from the journal
    [g] = back.groups
    # every sample from the start to the kill: no gap in the firmware's DAQ clock
    assert g.t_s and g.missing() == 0
    assert g.t_s[0] <= 2 * PERIOD_S
    assert g.t_s[-1] >= killed_at - LOSS_S, (g.t_s[-1], killed_at)
    assert g.t_s[-1] <= killed_at + 2 * PERIOD_S


# ------------------------------------------------------------------ the journal itself
def _lists() -> list[JournalList]:
    rows = tuple(MEAS_BY_NAME[n] for n in ("law_output_uv", "node_state"))
    return [JournalList("ctrl10ms", 0, 1, rows, (8, 4))]


def test_a_journal_reads_back_and_a_line_cut_by_a_kill_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "m.journal.jsonl"
    w = JournalWriter(path, _lists(), epoch_s=10.0, calibration=None)
    for k in range(25):
        w.add(0, 10_000_000_000 + k * 10_000_000, k * 10_000_000, [k * 1000, 2])
    # the samples not yet written are fewer than FLUSH_SAMPLES, and nothing else is lost
    assert 25 - _sample_lines(path) < FLUSH_SAMPLES
    w.flush()
    assert _sample_lines(path) == 25
    with path.open("ab") as f:  # a kill in the middle of the next write
        f.write(b"[0,10250000000,2500")
    j = read_journal(path)
    assert j.cut and not j.complete and len(j.samples[0]) == 25
    m = Measurement.from_journal(path)
    assert m.groups[0].t_s[-1] == pytest.approx(0.24)
    assert m.channel("law_output_uv")[1].raw == [k * 1000 for k in range(25)]
    assert m.recovered is not None and "25 samples up to 0.240 s" in m.recovered


def test_a_finished_journal_is_complete_and_its_mf4_removes_it(tmp_path: Path) -> None:
    path = tmp_path / "measurements.journal.jsonl"
    w = JournalWriter(path, _lists(), epoch_s=10.0, calibration=None)
    w.add(0, 10_000_000_000, 0, [5, 2])
    w.close(end={"dtos_received": 2})
    m = Measurement.from_journal(path)
    assert m.recovered is None and m.problems() == []
    m.write_mf4(tmp_path / "measurements.mf4")
    assert not path.exists()


@pytest.mark.parametrize(
    ("text", "why"),
    [
        (b"", "empty"),
        (b"\xff\xfe", "not UTF-8"),
        (b'{"format": "other"}\n', "no 'pneubench-daq-journal' header"),
        (b'{"format": "pneubench-daq-journal", "version": 9}\n', "version 9"),
        (b'{"format": "pneubench-daq-journal", "version": 1, "epoch_s": NaN, "lists": []}\n',
         "epoch_s"),
        (b'{"format": "pneubench-daq-journal", "version": 1, "epoch_s": 0, "lists": '
         b'[{"name": "x", "event": 0, "prescaler": 1, "variables": ["nope"], '
         b'"dto_bytes": [8]}]}\n', "list 0 is malformed"),
    ],
    ids=["empty", "binary", "foreign", "version", "nan-epoch", "unknown-variable"],
)  # fmt: skip
def test_a_file_that_is_not_a_journal_is_one_line_naming_it(
    tmp_path: Path, text: bytes, why: str
) -> None:
    path = tmp_path / "x.journal.jsonl"
    path.write_bytes(text)
    with pytest.raises(InputError, match=why) as exc:
        read_journal(path)
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def test_a_garbled_sample_in_the_middle_is_refused_with_its_line(tmp_path: Path) -> None:
    path = tmp_path / "x.journal.jsonl"
    w = JournalWriter(path, _lists(), epoch_s=0.0, calibration=None)
    w.add(0, 0, 0, [1, 2])
    w.close()
    with path.open("a") as f:
        f.write("[0, 1, 2, 3]\n[9, 0, 0, 1, 2]\n")
    with pytest.raises(InputError, match="line 3: 1 values"):
        read_journal(path)
