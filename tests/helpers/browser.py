"""Headless Chromium: a page looked at as a person would, in a screenshot.

:func:`screenshot` skips the test (with the reason) where there is no Chromium;
``.ci/run`` installs Debian's ``chromium`` when it is missing, so CI never skips it.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def screenshot(page: Path, tmp: Path, *, size: str = "1280,2000", timeout_s: float = 120) -> Path:
    """A PNG of ``page`` (a file) as headless Chromium renders it."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("no chromium here (Debian: apt-get install chromium; .ci/run installs it)")
    profile = tmp / "chromium-profile"
    profile.mkdir(parents=True, exist_ok=True)
    out = tmp / f"{page.stem}.png"
    subprocess.run(
        [exe, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={out}",
         f"--window-size={size}", page.resolve().as_uri()],
        capture_output=True, timeout=timeout_s, check=False,
    )  # fmt: skip
    assert out.is_file() and out.stat().st_size > 10_000, f"chromium wrote no screenshot of {page}"
    return out
