"""host.analysis.metrics_types says what metrics.schema.json says, key for key."""

from __future__ import annotations

from typing import Any

import pytest
from helpers.schema import SCHEMA

from host.analysis import metrics_types as mt


def _keys(td: Any) -> set[str]:
    return set(td.__required_keys__ | td.__optional_keys__)


def test_metrics_has_every_top_level_property_of_the_schema_and_no_other() -> None:
    schema_keys = set(SCHEMA["properties"])
    ours = _keys(mt.Metrics)
    assert ours == schema_keys, (
        f"only in the schema: {sorted(schema_keys - ours)}; "
        f"only in Metrics: {sorted(ours - schema_keys)}"
    )


def test_every_required_key_of_the_schema_is_a_key_of_metrics() -> None:
    assert set(SCHEMA["required"]) <= _keys(mt.Metrics)


@pytest.mark.parametrize(
    ("typed", "definition"),
    [
        (mt.Percentiles, "percentiles"),
        (mt.StepMetrics, "step"),
        (mt.TrialMetrics, "trial"),
        (mt.GainChangeRecord, "gain_change"),
        (mt.KillRecord, "kill"),
        (mt.EventRecord, "event"),
        (mt.CheckRecord, "check"),
        (mt.JudgementRecord, "judgement"),
    ],
)
def test_each_nested_type_matches_its_schema_definition(typed: Any, definition: str) -> None:
    d = SCHEMA["$defs"][definition]
    assert _keys(typed) == set(d["properties"]), definition
    assert set(typed.__required_keys__) == set(d["required"]), definition


def test_experiment_matches_the_schema() -> None:
    obj = next(o for o in SCHEMA["properties"]["experiment"]["oneOf"] if o["type"] == "object")
    assert _keys(mt.ExperimentId) == set(obj["properties"]) == set(obj["required"])
