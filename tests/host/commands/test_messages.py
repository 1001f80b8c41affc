"""Messages a newcomer meets: each says what is wrong and what to do, in one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import firmware_c
from host.base.errors import UsageError
from host.commands import firmware_c as fwc_cmd
from host.commands.cli import main


def test_generate_never_writes_into_an_installed_package(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    site = tmp_path / "lib" / "python3.11" / "site-packages" / "firmware_c"
    (site / "src").mkdir(parents=True)
    (site.parent / "pyproject.toml").write_text("")  # even a stray one beside it
    monkeypatch.setattr(firmware_c, "C_DIR", site)
    monkeypatch.setattr(fwc_cmd.pkg, "C_DIR", site)
    elsewhere = tmp_path / "work"
    elsewhere.mkdir()
    with pytest.raises(UsageError, match="rewrites the generated sources of a pneubench checkout"):
        fwc_cmd.checkout_generated_dir(elsewhere)


def test_generate_writes_into_the_checkout_it_is_run_from(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    clone = tmp_path / "clone"
    (clone / "firmware_c" / "src").mkdir(parents=True)
    (clone / "pyproject.toml").write_text("")
    monkeypatch.setattr(fwc_cmd.pkg, "C_DIR", tmp_path / "site-packages" / "firmware_c")
    assert (
        fwc_cmd.checkout_generated_dir(clone / "firmware_c") == clone / "firmware_c" / "generated"
    )


def test_replay_of_a_real_time_trace_says_it_needs_a_lock_step_one(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from host.analysis.trace import open_record_writer, read
    from host.bench.lockstep import BenchOptions, run
    from host.scenarios.scenario import load

    res = run(BenchOptions(scenario=load("paper-tracking", duration_s=0.3), out_dir=tmp_path,
                           plots=False))  # fmt: skip
    writer = open_record_writer(tmp_path / "wall.blf")
    for k, r in enumerate(read(res.trace_path)):  # the same frames, on a jittery wall clock
        writer.write(type(r)(r.t_s + 0.0013 * (k % 3), r.can_id, r.data))
    writer.stop()
    assert main(["firmware-c", "replay", str(tmp_path / "wall.blf")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: replay needs a lock-step trace") and "DIFFERS" not in err
    assert json.loads(res.metrics_path.read_text())["clock"] == "lockstep"


def test_a_trc_trace_names_itself_in_its_header_not_the_partial_file(tmp_path: Path) -> None:
    assert (
        main(
            [
                "run",
                "--duration",
                "0.1",
                "--trace",
                "trace.trc",
                "--out",
                str(tmp_path),
                "--quiet",
                "--no-plots",
            ]
        )
        == 3
    )  # fmt: skip  (0.1 s: no step to settle)
    header = (tmp_path / "trace.trc").read_text().splitlines()[:8]
    assert any(line.strip() == f";   {tmp_path / 'trace.trc'}" for line in header), header
    assert not any("partial" in line for line in header)


def test_a_wrong_bus_url_names_it_and_hints_at_the_bus_server(capsys) -> None:  # noqa: ANN001
    assert main(["gains", "get", "-i", "remote", "-c", "ws://127.0.0.1:1/"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "ws://127.0.0.1:1/" in err and "pneubench bus-server" in err


@pytest.mark.parametrize("suffix", [".log", ".csv", ".trc", ".blf"])
def test_report_on_a_file_that_is_not_a_trace_says_so_in_one_line(
    tmp_path: Path, capsys, suffix: str
) -> None:  # noqa: ANN001
    path = tmp_path / f"notes{suffix}"
    path.write_text("hello world\nfoo bar baz\n1 2 3 4 5 6\n")
    assert main(["report", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is it a trace?" in err, err
    assert "too many values" not in err.split("(")[0]


def test_the_mf4_hint_works_in_a_checkout_and_from_an_index(monkeypatch) -> None:  # noqa: ANN001
    from host.analysis import trace

    monkeypatch.setattr(trace.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(trace.TraceError) as caught:
        trace.check_trace_path(Path("t.mf4"))
    assert "pip install asammdf" in str(caught.value) and "'.[mf4]'" in str(caught.value)
