"""The exit status a run's own metrics.json says it must have (the verdict's)."""

from __future__ import annotations

import json
from pathlib import Path

from host.analysis.verdict import Verdict, exit_status


def status_of(metrics: Path | dict) -> int:
    """The exit status of the verdict in ``metrics`` (a metrics.json path, or its dict)."""
    m = json.loads(Path(metrics).read_text()) if not isinstance(metrics, dict) else metrics
    return exit_status(Verdict.parse(m["verdict"]))
