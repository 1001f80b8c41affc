"""JSON files that a crash or a kill never leaves half-written, and a reader that tolerates one.

Every JSON the tool writes (metrics.json, a node's stats file, a benchmark's
figures) goes through :func:`write_json`: a temporary file beside the
target, then an atomic rename.  :func:`read_json` returns None for a file
that is missing, unreadable or not a JSON object, which is how a reader
treats the stats of a node that never started.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def write_json(path: Path, data: Any, *, indent: int | None = 2) -> None:
    """Write ``data`` atomically (the temporary name is per process: writers may race)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=indent) + "\n")
    os.replace(tmp, path)


def read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path``, or None if there is none to read."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None
