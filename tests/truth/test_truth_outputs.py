"""What a run leaves in its folder is one run's, whole or said to be partial.

Issue 22: two runs into one ``--out`` at once left one's metrics.json beside the other's
trace; a full disk ended a run with four lines (a ``No space left on device`` and three
buses not shut down) and no word of what had been written.  Now a folder has one writer
at a time (:mod:`host.base.outdir`), and a trace write that fails stops the run, closes
everything and says in one line what the trace holds and whether metrics.json says so.
"""

from __future__ import annotations

import errno
import json
import logging
import subprocess
import sys
from pathlib import Path

import can.io.blf
import pytest

from host.analysis.trace import read
from host.base.outdir import OutputBusy, claim
from host.commands.cli import main
from tests.helpers.procutil import HANG_S, cli

SCENARIO = """
name = "short"
controller = "ilc"
duration_s = 3.0
[[reference]]
hold = 0.1
for_s = 3.0
[plant]
orientation = "horizontal"
initial_position_m = 0.1
"""


@pytest.fixture
def scenario(tmp_path: Path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(SCENARIO)
    return path


HOLDER = (
    "import sys\nfrom host.base.outdir import claim\n"
    "with claim(sys.argv[1]):\n    print('held', flush=True)\n    sys.stdin.read()\n"
)
"""A process that holds a folder until its stdin closes."""


def test_a_second_writer_of_a_folder_fails_at_once_and_writes_nothing(
    tmp_path: Path, scenario: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        rc = main(["run", "--scenario", str(scenario), "--out", str(out), "--no-plots"])
        err = capsys.readouterr().err.strip()
        assert rc == 2
        assert err.splitlines() == [err] and err.startswith(f"error: {out} is in use: pid ")
        assert f"pid {holder.pid} is writing into it" in err
        assert list(out.iterdir()) == []  # nothing written, not even a partial trace
    finally:
        holder.communicate("", timeout=HANG_S)
    assert main(["run", "--scenario", str(scenario), "--out", str(out), "--no-plots"]) in (0, 1)
    assert {p.name for p in out.iterdir()} == {"metrics.json", "trace.blf"}


def test_a_process_may_claim_a_folder_it_holds(tmp_path: Path) -> None:
    with claim(tmp_path), claim(tmp_path / "." / ""):
        pass
    with claim(tmp_path):  # released: claimed again at once
        pass


def test_the_lock_goes_with_its_holder(tmp_path: Path) -> None:
    """A holder that dies (SIGKILL) leaves the folder free: the kernel drops the flock."""
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
    with pytest.raises(OutputBusy):
        with claim(tmp_path):
            pass
    holder.kill()
    holder.wait(timeout=HANG_S)
    with claim(tmp_path):
        pass


@pytest.mark.slow
@pytest.mark.processes
def test_an_ilc_and_a_pid_run_into_one_folder_never_contradict_each_other(
    tmp_path: Path, scenario: Path
) -> None:
    out = tmp_path / "shared"
    runs = [
        subprocess.Popen(
            cli(
                "run",
                "--scenario",
                str(scenario),
                "--controller",
                c,
                "--out",
                str(out),
                "--no-plots",
                "--quiet",
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for c in ("ilc", "pid")
    ]
    results = [(r.wait(timeout=HANG_S * 4), r.communicate()[1]) for r in runs]
    busy = [err for rc, err in results if rc == 2]
    for err in busy:
        assert err.strip().splitlines() == [err.strip()] and "is in use" in err
    m = json.loads((out / "metrics.json").read_text())
    from host.analysis.metrics import decode

    assert decode(read(out / "trace.blf")).controller == {"ilc": 0, "pid": 1}[m["controller"]]
    assert not (out / "trace.partial.blf").exists()


# -- a full disk -------------------------------------------------------------------------------


def _disk_full_after(monkeypatch: pytest.MonkeyPatch, containers: int) -> None:
    """python-can's BLF writer fails with ENOSPC from its ``containers``+1-th container on."""
    real = can.io.blf.BLFWriter._flush
    calls = {"n": 0}

    def flush(self: can.io.blf.BLFWriter) -> None:
        calls["n"] += 1
        if calls["n"] > containers:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(self)

    monkeypatch.setattr(can.io.blf.BLFWriter, "_flush", flush)


def test_a_full_disk_is_one_line_and_metrics_json_says_what_was_written(
    tmp_path: Path,
    scenario: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
) -> None:
    _disk_full_after(monkeypatch, 5)
    out = tmp_path / "full"
    with caplog.at_level(logging.WARNING):
        rc = main(["run", "--scenario", str(scenario), "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.splitlines() == [err], err
    assert "No space left on device" in err and "the run stopped there" in err
    assert "kept as trace.blf" in err and "metrics.json says what was run and written" in err
    assert not [r for r in caplog.records if "not properly shut down" in r.getMessage()]
    m = json.loads((out / "metrics.json").read_text())
    frames = len(read(out / "trace.blf"))
    assert f"its file holds the first {frames} frames" in m["trace_error"]
    assert m["clean"] is False and m["interrupted"] is True
    assert [e["kind"] for e in m["events"] if e["kind"] == "truncated"] == ["truncated"]
    monkeypatch.undo()
    # a trace cut short: the report is INCONCLUSIVE (what was not recorded cannot be told)
    assert main(["report", str(out / "trace.blf"), "--out", str(tmp_path / "rep")]) == 3
    assert "truncated trace: 1" in capsys.readouterr().out


def test_when_metrics_json_cannot_be_written_either_the_earlier_run_stays_whole(
    tmp_path: Path,
    scenario: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "full"
    assert main(["run", "--scenario", str(scenario), "--out", str(out), "--no-plots"]) in (0, 1)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    _disk_full_after(monkeypatch, 2)
    from host.analysis import artifacts
    from host.base.errors import StorageError

    def full(path: Path, data: object, **_: object) -> None:
        raise StorageError(f"cannot write {path}: No space left on device")

    monkeypatch.setattr(artifacts, "write_json", full)
    rc = main(["run", "--scenario", str(scenario), "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.splitlines() == [err], err
    assert "metrics.json could not be written either" in err
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.name != "trace.partial.blf"}
    assert after == before  # the earlier run's trace and metrics, untouched and together
    assert (out / "trace.partial.blf").exists()
