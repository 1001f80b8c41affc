"""The live view's samples: a run's frames as one flat sample per tick, in the metrics' ticks."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from dbc import PERIOD_S
from host.analysis import metrics
from host.analysis.trace import Record
from host.bench.lockstep import BenchOptions, simulate
from host.live.stream import ERROR_KEY, SampleStore, TickDecoder
from host.scenarios.scenario import load
from tests.helpers.hyp import light

EPOCH = 1_700_000_000.0


@pytest.fixture(scope="module")
def run_frames(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Record], metrics.Series]:
    """A short lock-step run's frames (stamped from a Unix epoch, as `pneubench run` does)."""
    sc = load("paper-tracking", duration_s=2.0)
    out = tmp_path_factory.mktemp("run")
    result = simulate(
        BenchOptions(scenario=sc, out_dir=Path(out), trace_name=None, plots=False, plant="pure",
                     epoch_s=EPOCH)
    )  # fmt: skip
    assert result.series is not None
    return result.records, result.series


def _decode_all(records: list[Record], t0: float | None, chunk: int) -> tuple[list, TickDecoder]:
    dec = TickDecoder(t0)
    rows = []
    for i in range(0, len(records), chunk):
        rows += dec.feed(records[i : i + chunk])
    rows += dec.flush()
    return rows, dec


def test_one_sample_per_tick_with_the_metrics_values(run_frames) -> None:
    records, series = run_frames
    rows, _ = _decode_all(records, EPOCH, 7)
    assert [int(r["tick"]) for r in rows] == list(range(len(series.t_s)))
    for r, k in zip(rows, range(len(rows)), strict=True):
        assert r["timestamp"] == pytest.approx(k * PERIOD_S, abs=1e-9)
        assert r["PLANT_FEEDBACK.RodPosition"] == series.position_m[k]
        assert r["SETPOINT.PositionSetpoint"] == series.setpoint_m[k]
        assert r["VALVE_COMMAND.ValveVoltage"] == series.valve_v[k]
        assert r["CONTROLLER_STATUS.NodeState"] == series.state[k]
        assert r[ERROR_KEY] == pytest.approx(series.setpoint_m[k] - series.position_m[k], abs=1e-12)


def test_tick_zero_found_from_the_frames_is_the_metrics_one(run_frames) -> None:
    records, _ = run_frames
    rows, dec = _decode_all(records, None, 50)
    assert dec.t0 == pytest.approx(metrics.experiment_window(records)[0], abs=1e-9)
    assert int(rows[0]["tick"]) == 0


@given(chunk=st.integers(1, 400))
@light
def test_how_frames_arrive_in_batches_does_not_change_the_samples(run_frames, chunk: int) -> None:
    records, _ = run_frames
    whole, _ = _decode_all(records, EPOCH, len(records))
    assert _decode_all(records, EPOCH, chunk)[0] == whole


def test_a_frame_failing_its_crc_is_counted_and_not_decoded(run_frames) -> None:
    records, _ = run_frames
    bad = list(records)
    i = next(j for j, r in enumerate(bad) if r.can_id == dbc.PLANT_FEEDBACK_ID and j > 100)
    k = round((bad[i].t_s - EPOCH) / PERIOD_S)
    data = bytearray(bad[i].data)
    data[3] ^= 0x10
    bad[i] = Record(bad[i].t_s, bad[i].can_id, bytes(data))
    rows, dec = _decode_all(bad, EPOCH, 64)
    assert dec.counters.crc_failures == {"PLANT_FEEDBACK": 1}
    assert "PLANT_FEEDBACK.RodPosition" not in rows[k]
    assert ERROR_KEY not in rows[k]
    # the next frame's alive counter is one further than the last one decoded: one lost
    assert dec.counters.lost == {"PLANT_FEEDBACK": 1}


def test_a_missing_frame_is_a_gap_in_its_alive_counter(run_frames) -> None:
    records, _ = run_frames
    drop = [j for j, r in enumerate(records) if r.can_id == dbc.VALVE_COMMAND_ID][50:53]
    kept = [r for j, r in enumerate(records) if j not in drop]
    _, dec = _decode_all(kept, EPOCH, 64)
    assert dec.counters.lost == {"VALVE_COMMAND": 3}
    assert dec.counters.crc_failures == {}


def test_a_frame_after_its_tick_was_complete_is_counted_late(run_frames) -> None:
    records, _ = run_frames
    dec = TickDecoder(EPOCH)
    first = [r for r in records if r.t_s < EPOCH + 10 * PERIOD_S]
    dec.feed(first)
    late = next(r for r in records if r.can_id == dbc.SETPOINT_ID)  # tick 0, again
    dec.feed([late])
    assert dec.counters.late == 1


def test_another_stream_merges_into_its_tick(run_frames) -> None:
    records, _ = run_frames
    dec = TickDecoder(EPOCH)
    dec.feed(records[:40])
    assert dec.merge(EPOCH + 150 * PERIOD_S + 0.003, {"daq.x": 1.5}) == []
    rows = dec.feed(records[40:]) + dec.flush()
    merged = [r for r in rows if "daq.x" in r]
    assert [int(r["tick"]) for r in merged] == [150]
    early = dec.merge(EPOCH + 3 * PERIOD_S, {"daq.x": 2.0})  # tick 3 is long complete
    assert early == [{"timestamp": pytest.approx(0.03), "tick": 3.0, "daq.x": 2.0}]


samples_st = st.lists(
    st.dictionaries(st.sampled_from(["a", "b", "c"]), st.floats(-1e6, 1e6), max_size=3),
    max_size=30,
)


@given(batches=st.lists(samples_st, max_size=4), cursor_at=st.integers(0, 200))
@light
def test_the_store_keeps_every_sample_nan_where_a_key_was_missing(batches, cursor_at) -> None:
    store = SampleStore()
    flat = [s for b in batches for s in b]
    for b in batches:
        store.append(b)
    assert len(store) == len(flat)
    cursor = min(cursor_at, len(flat))
    n, cols = store.since(cursor)
    assert n == len(flat)
    for key, col in cols.items():
        want = [s.get(key, math.nan) for s in flat[cursor:]]
        assert len(col) == len(want)
        assert all(
            (math.isnan(a) and math.isnan(b)) or a == b for a, b in zip(col, want, strict=True)
        )
    for key in {k for s in flat for k in s}:
        last = next(s[key] for s in reversed(flat) if key in s)
        assert store.last(key) == last
