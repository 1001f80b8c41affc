"""metrics.json checked against its JSON Schema (host/analysis/metrics.schema.json)."""

from __future__ import annotations

import json
from typing import Any

import jsonschema

from host.analysis.results import SCHEMA_PATH

SCHEMA = json.loads(SCHEMA_PATH.read_text())


def validate(metrics: dict[str, Any]) -> None:
    """Raise jsonschema.ValidationError unless ``metrics`` follows the schema."""
    jsonschema.validate(metrics, SCHEMA, cls=jsonschema.Draft202012Validator)
