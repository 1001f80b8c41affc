"""Metric definitions on synthetic traces whose answers are known by hand."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
import tests.helpers.metrics_reference as reference
from host.analysis import metrics
from host.analysis.frames import FrameTable
from host.analysis.metrics import PERIOD_S, compute, lost_by_id
from host.analysis.trace import Record
from host.bench.lockstep import BenchOptions, simulate
from host.scenarios.scenario import parse
from tests.helpers.frames import frames_of
from tests.helpers.hyp import heavy, light


def _step_response(
    n_before: int, n: int, target: float, tau_s: float, overshoot: float = 0.0
) -> tuple[list[float], list[float]]:
    ref = [0.0] * n_before + [target] * n
    pos = [0.0] * n_before
    for k in range(n):
        t = k * PERIOD_S
        y = target * (1 - math.exp(-t / tau_s))
        if overshoot:
            y += target * overshoot * math.exp(-(((t - 0.5) / 0.1) ** 2))
        pos.append(y)
    return ref, pos


def test_first_order_step_rise_and_settling() -> None:
    tau = 0.1
    ref, pos = _step_response(50, 500, 0.1, tau)
    m = compute(frames_of(ref, pos))
    # 10-90 % of a first-order lag: tau * ln 9, to one sample
    assert m["rise_time_s"] == pytest.approx(tau * math.log(9), abs=PERIOD_S)
    assert m["overshoot_pct"] == pytest.approx(0.0, abs=0.01)
    # 2 % settling: tau * ln 50, to one sample (plus the 1 um position LSB)
    assert m["settling_time_s"] == pytest.approx(tau * math.log(50), abs=2 * PERIOD_S)
    assert m["tracking_within_2mm"] is True
    assert len(m["steps"]) == 1 and m["steps"][0]["t_s"] == pytest.approx(0.5)


def test_overshoot_in_percent_of_the_step() -> None:
    ref, pos = _step_response(10, 300, 0.1, 0.05, overshoot=0.135)
    m = compute(frames_of(ref, pos))
    assert m["overshoot_pct"] == pytest.approx(13.5, abs=0.1)


def test_ise_is_sampled_integral_of_squared_error() -> None:
    ref = [0.0] * 10 + [0.1] * 90
    pos = [0.0] * 100
    m = compute(frames_of(ref, pos))
    assert m["ise_m2s"] == pytest.approx(90 * 0.1**2 * PERIOD_S, rel=1e-6)
    assert m["tracking_within_2mm"] is False
    assert m["settling_time_s"] is None


def test_max_error_after_settling_and_2mm_band() -> None:
    ref, pos = _step_response(10, 400, 0.1, 0.05)
    pos[300] += 0.0015  # a 1.5 mm blip after settling: inside +-2 mm, outside 2 % band
    m = compute(frames_of(ref, pos))
    assert m["tracking_within_2mm"] is True
    assert m["max_abs_error_m"] == pytest.approx(0.0015, abs=2e-6)


def test_frames_lost_counts_counter_gaps_and_wraps() -> None:
    ref, pos = _step_response(10, 90, 0.1, 0.05)
    assert compute(frames_of(ref, pos))["frames_lost"] == 0
    assert compute(frames_of(ref, pos, drop={20, 21, 22}))["frames_lost"] == 3
    # 16 consecutive drops leave the counter in step: only the timestamps show them
    assert compute(frames_of(ref, pos, drop=set(range(30, 46))))["frames_lost"] == 16
    assert compute(frames_of(ref, pos, drop={5}))["ticks_missing"]["position"] == 1


def _lost_frame_by_frame(records: list[Record]) -> dict[int, list[tuple[float, int]]]:
    """The gap rule of ``lost_by_id``, frame by frame (as it was before it took arrays): on the
    frames of the DBC's length (a malformed frame's byte 1 is no counter)."""
    gaps: dict[int, list[tuple[float, int]]] = {}
    last: dict[int, tuple[float, int]] = {}
    for rec in records:
        if rec.can_id not in dbc.PERIODIC_IDS or len(rec.data) != dbc.frame_length(rec.can_id):
            continue
        counter = rec.data[1] & 0x0F
        if rec.can_id in last:
            t_prev, c_prev = last[rec.can_id]
            gap_c = (counter - c_prev - 1) % 16
            by_time = max(round((rec.t_s - t_prev) / PERIOD_S) - 1, 0)
            n = gap_c + 16 * max(round((by_time - gap_c) / 16), 0)
            if n:
                gaps.setdefault(rec.can_id, []).append((rec.t_s, n))
        last[rec.can_id] = (rec.t_s, counter)
    return gaps


_gap_traces = st.lists(
    st.tuples(
        # time steps that land on and beside the rounding points of both rounds
        st.sampled_from([0.0, 0.001, 0.005, 0.01, 0.015, 0.02, 0.085, 0.16, 0.165, 0.4, 2.5]),
        st.sampled_from([*dbc.PERIODIC_IDS, 0x7FF]),
        st.binary(max_size=8),
    ),
    max_size=200,
)


@pytest.mark.slow
@given(steps=_gap_traces, start=st.floats(-10, 10))
@light
def test_lost_by_id_on_arrays_counts_as_frame_by_frame(steps, start: float) -> None:
    records, t = [], start
    for dt, can_id, data in steps:
        t += dt
        records.append(Record(t, can_id, data))
    got = lost_by_id(records)
    expected = _lost_frame_by_frame(records)
    assert got == expected and list(got) == list(expected)  # the same ids in the same order
    assert all(type(t) is float and type(n) is int for g in got.values() for t, n in g)


def test_empty_trace_is_an_error() -> None:
    with pytest.raises(ValueError, match="no frames"):
        compute([])


# ---------------------------------------------------------------------- decoding as arrays
# decode, window, experiment_window and lost_by_id run on the frames as arrays
# (host.analysis.frames.FrameTable); tests/helpers/metrics_reference.py keeps the
# frame-by-frame decoding they replaced, and these hold the two equal on drawn traces.


@pytest.fixture(scope="module")
def base_trace() -> list[Record]:
    """A short bench run's frames (a step, INFO frames, every periodic id)."""
    sc = parse({"name": "base", "duration_s": 1.3, "reference": [
        {"hold": 0.0, "for_s": 0.3}, {"hold": 0.05, "for_s": 1.0}]})  # fmt: skip
    opts = BenchOptions(scenario=sc, out_dir=Path("."), trace_name=None, plots=False)
    return simulate(opts).records


def _mangled(data: st.DataObject, base: list[Record]) -> list[Record]:
    """``base`` with frames dropped, repeated, corrupted, cut, moved, and foreign ones added."""
    out: list[Record] = []
    for rec in base:
        what = data.draw(st.sampled_from(["keep"] * 12 + ["drop", "twice", "flip", "cut", "move",
                                                          "foreign"]))  # fmt: skip
        if what == "drop":
            continue
        if what == "flip":
            at = data.draw(st.integers(0, len(rec.data) - 1))
            raw = bytearray(rec.data)
            raw[at] ^= 1 << data.draw(st.integers(0, 7))
            rec = Record(rec.t_s, rec.can_id, bytes(raw))
        elif what == "cut":
            rec = Record(rec.t_s, rec.can_id, rec.data[: data.draw(st.integers(0, len(rec.data)))])
        elif what == "move":
            rec = Record(rec.t_s + data.draw(st.sampled_from([-0.006, -0.01, 0.004, 0.01, 0.3])),
                         rec.can_id, rec.data)  # fmt: skip
        out.append(rec)
        if what == "twice":
            out.append(rec)
        if what == "foreign":
            out.append(Record(rec.t_s, data.draw(st.integers(0, 0x7FF)),
                              data.draw(st.binary(min_size=0, max_size=12))))  # fmt: skip
    return out


def _same(a: object, b: object) -> bool:
    """Equal, NaN equal to NaN (lists of floats, dicts, dataclasses)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        return type(a) is type(b) and _same(vars(a), vars(b))
    return type(a) is type(b) and a == b


@heavy
@given(data=st.data(), t0=st.sampled_from([None, 0.0, 0.05]))
def test_decoding_as_arrays_is_the_frame_by_frame_decoding(
    base_trace: list[Record], data: st.DataObject, t0: float | None
) -> None:
    records = _mangled(data, base_trace)
    assert _same(metrics.lost_by_id(records), reference.lost_by_id(records))
    assert metrics.experiment_window(records) == reference.experiment_window(records)
    start = 0.0 if t0 is None else t0
    assert metrics.window(records, start, 100).records() == reference.window(records, start, 100)
    assert _same(metrics.decode(records, t0=t0), reference.decode(records, t0=t0))


def test_a_trace_given_as_a_table_gives_the_metrics_of_its_records(
    base_trace: list[Record],
) -> None:
    table = FrameTable.from_records(base_trace)
    assert table.records() == base_trace
    assert compute(table) == compute(base_trace)
