"""``pneubench run --live`` and ``pneubench live``: options the page cannot take, refused in one
line; the measurement the page's runs keep."""

from __future__ import annotations

from pathlib import Path

import pytest

from host.commands.cli import main


@pytest.mark.parametrize(
    ("extra", "said"),
    [
        (["--measure", "law_output", "--processes"],
         "the page's --measure runs in lock-step: drop --processes"),
        (["--measure", "no_such"], "--measure: "),
        (["--measure", "law_output", "--no-trace"], "drop --no-trace"),
        (["--time-scale", "2"], "--live runs the page's bench: drop --time-scale"),
        (["--xcp"], "--live runs the page's bench: drop --xcp"),
    ],
)  # fmt: skip
def test_an_option_the_page_run_does_not_take_is_one_line_and_nothing_starts(
    extra: list[str], said: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["run", "--live", "--live-port", "0", "--out", str(tmp_path / "run"), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert said in err
    assert not (tmp_path / "run").exists()  # nothing ran, nothing written


@pytest.mark.parametrize(
    ("extra", "said"),
    [
        (["--measure", "law_output", "--processes"],
         "the page's --measure runs in lock-step: drop --processes"),
        (["--measure", "no_such"], "--measure: "),
        (["--prescaler", "4"], "--prescaler applies to --measure"),
    ],
)  # fmt: skip
def test_live_refuses_a_measurement_it_cannot_take_in_one_line(
    extra: list[str], said: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["live", "--port", "0", "--out", str(tmp_path / "live"), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert said in err
    assert not (tmp_path / "live").exists()


def test_the_pages_runs_keep_the_measurement_the_bench_was_started_with(tmp_path: Path) -> None:
    """``pneubench live --measure``: a run started from the page measures in lock-step, and a
    real-time one (DAQ is lock-step only) measures nothing; the next lock-step run does again."""
    from bokeh.document import Document

    from host.gains.daq import parse_names
    from host.live.page import LivePage
    from host.live.session import LiveBench

    measure = tuple(parse_names("law_output,pid_integrator"))
    page = LivePage(LiveBench(tmp_path, measure=measure, prescaler=2), Document())
    first = page._request()
    assert (first.processes, first.measure, first.prescaler) == (False, measure, 2)
    page.mode.value = next(m for m in page.mode.options if m != "lock-step")
    assert page._request().processes and page._request().measure == ()
    page.mode.value = "lock-step"
    assert page._request().measure == measure
