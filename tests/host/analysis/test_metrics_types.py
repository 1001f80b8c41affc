"""host.analysis.metrics_types says what metrics.schema.json says, key for key."""

from __future__ import annotations

from typing import Any

import pytest

from host.analysis import metrics_types as mt
from tests.helpers.schema import SCHEMA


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


def test_the_typed_parts_written_elsewhere_have_the_schemas_keys() -> None:
    """The TypedDicts the bench and the nodes write into metrics.json name the schema's
    properties, no more and no fewer (required: at least the schema's, but for the DAQ's
    ``problems``, which measurement.summary sets last)."""
    from host.bench.lateness import LateFrameJson, SchedulingNote
    from host.nodes.firmware import FirmwareFigures

    defs = SCHEMA["$defs"]
    cases = [
        (LateFrameJson, defs["late_frame"], set()),
        (FirmwareFigures, defs["firmware"], set()),
        (mt.MeasurementSummary, defs["measurement"], {"problems"}),
        (mt.MeasurementList, defs["measurement"]["properties"]["lists"]["items"], set()),
        (SchedulingNote, SCHEMA["properties"]["scheduling"], set()),
    ]
    for typed, d, set_last in cases:
        assert _keys(typed) == set(d["properties"]), typed.__name__
        assert set(d["required"]) - set(typed.__required_keys__) == set_last, typed.__name__
