"""Results are meant to be shared: every file pneubench writes gets the user's umask's mode."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from host.base.jsonfile import write_json
from host.commands.cli import main


@pytest.fixture
def umask() -> Iterator[int]:
    old = os.umask(0o022)
    yield 0o022
    os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077, 0o002])
def test_an_atomic_write_gets_the_mode_of_a_plain_open(tmp_path: Path, mask: int) -> None:
    old = os.umask(mask)
    try:
        write_json(tmp_path / "a.json", {"x": 1})
        with open(tmp_path / "plain", "w"):
            pass
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a.json") == _mode(tmp_path / "plain") == 0o666 & ~mask


def test_a_run_its_metrics_and_the_a2l_are_readable_like_its_trace(
    tmp_path: Path, umask: int
) -> None:
    out = tmp_path / "run"
    main(["run", "--duration", "0.2", "--out", str(out), "--quiet", "--no-plots"])
    assert main(["a2l", "--out", str(tmp_path / "pneubench.a2l")]) == 0
    assert _mode(out / "metrics.json") == _mode(out / "trace.blf") == 0o644
    assert _mode(tmp_path / "pneubench.a2l") == 0o644
