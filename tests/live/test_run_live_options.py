"""``pneubench run --live``: the options the page's run does not take, refused in one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from host.cli import main


@pytest.mark.parametrize(
    ("extra", "said"),
    [
        (["--measure", "law_output", "--processes"],
         "--live --measure runs in lock-step: drop --processes"),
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
