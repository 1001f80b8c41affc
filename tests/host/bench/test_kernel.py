"""The kernel engine's parts, and when it runs: its generated codec, its CRC, the engine choice.

The kernel's frames against the bus path's, over the shipped scenarios and drawn ones, are
in tests/golden/test_golden.py; here: the pieces it is built from and the rules around it.
"""

from __future__ import annotations

import json
import math
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from dbc import e2e
from dbc.codec import codec
from host.base.errors import BenchError, UsageError
from host.bench import engines, kernel, kernel_codec
from host.bench.lockstep import BenchOptions
from host.bench.lockstep import run as bus_run
from host.interfaces.faultspec import from_mapping
from host.scenarios.scenario import GainChange, load, parse
from sim_bridge import params as plant_params
from sim_bridge.sensor import delayed
from tests.helpers.c_twin import need_c
from tests.helpers.hyp import heavy, light
from tests.helpers.schema import validate

HOLD = {"name": "hold", "duration_s": 0.3, "reference": [{"hold": 0.05, "for_s": 0.3}]}


def _physical(frame_id: int, name: str) -> st.SearchStrategy[float]:
    lo, hi = codec(frame_id).limits(name)
    return st.floats(float(lo), float(hi))


@light
@given(data=st.data())
def test_the_generated_packers_are_the_nodes_packers_bit_for_bit(data: st.DataObject) -> None:
    """Each packer the loop calls writes what the node's dbc.codec packer writes."""
    for name, (frame_id, kind, names) in kernel_codec.CODEC.items():
        if kind != "pack":
            continue
        values = [data.draw(_physical(frame_id, n), label=f"{name}.{n}") for n in names]
        out = np.zeros(8, np.uint8)
        getattr(kernel_codec, name)(out, 0, *values)
        want = codec(frame_id).packer(names)(*values)
        assert bytes(out[: len(want)]) == bytes(want), name


@light
@given(raw=st.binary(min_size=8, max_size=8))
def test_the_generated_unpackers_are_the_nodes_unpackers(raw: bytes) -> None:
    for name, (frame_id, kind, names) in kernel_codec.CODEC.items():
        if kind == "unpack":
            buf = np.frombuffer(raw, np.uint8)
            assert getattr(kernel_codec, name)(buf, 0) == codec(frame_id).unpacker(names)(raw)


@light
@given(
    frame_id=st.sampled_from(dbc.PROTECTED_FRAME_IDS),
    raw=st.binary(min_size=8, max_size=8),
    counter=st.integers(0, 15),
)
def test_protect_in_through_the_byte_table_is_e2e_protect(
    frame_id: int, raw: bytes, counter: int
) -> None:
    n = dbc.frame_length(frame_id)
    data_id = dbc.e2e_data_id(frame_id)
    want = bytearray(raw[:n])
    e2e.protect(data_id, want, counter)
    buf = np.frombuffer(raw, np.uint8).copy()
    e2e.protect_in(e2e.crc_table(), e2e.crc_start(data_id), buf, 0, n, counter)
    assert bytes(buf[:n]) == bytes(want)
    assert e2e.crc_in(e2e.crc_table(), e2e.crc_start(data_id), buf, 0, n) == want[0]


@given(
    delay=st.integers(1, 6),
    xs=st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=40),
)
def test_the_sensor_delay_line_reads_as_a_queue_of_the_last_readings(
    delay: int, xs: list[float]
) -> None:
    """Reading k is the true position of reading k - delay, the first one's until then."""
    line = [0.0] * (delay + 1)
    queue: deque[float] = deque()
    for k, x in enumerate(xs):
        queue.append(x)
        want = queue[0] if len(queue) <= delay else queue.popleft()
        assert delayed(line, k, x, delay) == want


@given(times=st.lists(st.floats(0.0, 1.0), max_size=6), n=st.integers(1, 120))
def test_gain_changes_are_pushed_at_the_ticks_the_bus_path_pushes_them(
    times: list[float], n: int
) -> None:
    """lockstep.run's rule, tick by tick: the first pending change whose time has come."""
    changes = tuple(GainChange(t, {}) for t in sorted(times))
    want = []
    pending = list(changes)
    for k in range(n):
        if pending and pending[0].t_s <= k * dbc.PERIOD_S + 1e-9:
            want.append((k, pending.pop(0)))
    assert kernel.change_ticks(changes, n) == want


# ---------------------------------------------------------------------- what runs where
def _opts(tmp_path: Path, **changes: object) -> BenchOptions:
    base = BenchOptions(scenario=parse(HOLD), out_dir=tmp_path, plots=False, firmware="c")
    for key, value in changes.items():
        setattr(base, key, value)
    return base


@pytest.mark.parametrize(
    ("change", "word"),
    [
        ({"clock": "realtime"}, "real time"),
        ({"firmware": "python"}, "python firmware"),
        ({"faults": (from_mapping("drop", {"p": 0.1}, where="t"),)}, "fault injection"),
        ({"bus_kwargs": {"interface": "virtual", "channel": "x"}}, "bus of the caller"),
        ({"plant_model": object()}, "test plant"),
        ({"nvm_path": Path("nvm.bin")}, "NVM"),
    ],
)
def test_what_the_kernel_cannot_do_is_named(tmp_path: Path, change: dict, word: str) -> None:
    why = kernel.unsupported(_opts(tmp_path, **change))
    assert why is not None and word in why


def test_the_kernel_refuses_to_run_what_it_cannot_do(tmp_path: Path) -> None:
    with pytest.raises(kernel.KernelUnavailable, match="python firmware"):
        kernel.run(_opts(tmp_path, firmware="python"))


def test_the_bus_engine_is_taken_as_asked(tmp_path: Path) -> None:
    got = engines.resolve("bus", None, _opts(tmp_path))
    assert (got.engine, got.firmware, got.note) == ("bus", "python", None)


def test_asking_the_kernel_for_the_python_firmware_falls_back_and_says_why_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    got = engines.resolve("kernel", "python", _opts(tmp_path))
    assert (got.engine, got.firmware) == ("bus", "python")
    assert got.note is not None and "python firmware" in got.note
    engines.say(got)
    engines.say(got)
    err = capsys.readouterr().err
    assert err.count("python firmware") == 1


def test_an_unknown_engine_is_refused(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="unknown engine"):
        engines.resolve("gpu", None, _opts(tmp_path))


@pytest.mark.c
def test_the_kernel_is_chosen_where_it_can_run(tmp_path: Path) -> None:
    need_c()
    got = engines.resolve("kernel", None, _opts(tmp_path))
    assert (got.engine, got.firmware, got.note) == ("kernel", "c", None)


# ---------------------------------------------------------------------- the kernel's edges
@pytest.mark.c
def test_a_burst_beyond_the_frame_arrays_grows_them_and_keeps_every_frame(
    tmp_path: Path,
) -> None:
    """Frame arrays full mid-run (here: made tiny): they grow, the trace is the same."""
    need_c()
    sc = load(str(Path(__file__).resolve().parents[2] / "golden" / "gain-change.toml"))
    sc = sc.replace(reference=sc.reference[:250])
    whole = kernel.run(_opts(tmp_path / "whole", scenario=sc, trace_name="t.blf"))
    run = kernel._Run(_opts(tmp_path / "tiny", scenario=sc, trace_name="t.blf"))
    run.frames = kernel._Frames.empty(40)
    tiny = run.finish()
    assert whole.trace_path is not None and tiny.trace_path is not None
    assert tiny.trace_path.read_bytes() == whole.trace_path.read_bytes()
    assert tiny.metrics["gain_changes"] == whole.metrics["gain_changes"]


@pytest.mark.c
def test_a_plant_that_cannot_be_integrated_fails_as_on_the_bus_with_the_same_partial_trace(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    need_c()
    # no scenario within the plant's physical ranges fails to integrate (sim_bridge/params.py):
    # the range is lifted here to reach the integrator's own refusal on both engines
    monkeypatch.delitem(plant_params.UPPER_BOUNDS, "hard_stop_stiffness_n_m")
    sc = parse({**HOLD, "plant": {"hard_stop_stiffness_n_m": 1e300}})
    errors = []
    for name, runner in (("bus", bus_run), ("kernel", kernel.run)):
        with pytest.raises(BenchError, match="could not be integrated") as info:
            runner(_opts(tmp_path / name, scenario=sc))
        errors.append(str(info.value).replace(str(tmp_path / name), "DIR"))
    assert errors[0] == errors[1]
    partial = [(tmp_path / n / "trace.partial.blf").read_bytes() for n in ("bus", "kernel")]
    assert partial[0] == partial[1]
    assert not any((tmp_path / n / "trace.blf").exists() for n in ("bus", "kernel"))


@pytest.mark.c
def test_the_kernel_reports_progress_to_the_end(tmp_path: Path) -> None:
    need_c()
    seen: list[tuple[int, int]] = []
    sc = parse({**HOLD, "duration_s": 12.0, "reference": [{"hold": 0.05, "for_s": 12.0}]})
    kernel.run(_opts(tmp_path, scenario=sc, progress=lambda k, n: seen.append((k, n))))
    assert seen[-1] == (sc.n_ticks, sc.n_ticks)
    assert [k for k, _ in seen] == sorted(k for k, _ in seen)
    assert len(seen) >= math.ceil(sc.n_ticks / kernel.SEGMENT_TICKS)


@pytest.mark.c
@heavy
@given(seconds=st.floats(0.01, 1.5))
def test_a_kernel_run_writes_what_the_bus_run_writes(
    tmp_path_factory: pytest.TempPathFactory, seconds: float
) -> None:
    """metrics.json and the trace file by the same names, the metrics valid by the schema."""

    need_c()
    sc = parse({**HOLD, "duration_s": seconds})
    tmp_path = tmp_path_factory.mktemp("run")
    res = kernel.run(_opts(tmp_path, scenario=sc))
    assert res.trace_path == tmp_path / "trace.blf" and res.trace_path.is_file()
    written = json.loads(res.metrics_path.read_text())
    validate(written)
    assert written["engine"] == "kernel" and written["sim_time_s"] == round(sc.n_ticks * 0.01, 6)


@pytest.mark.c
def test_an_evaluation_leaves_the_records_out_and_its_metrics_unchanged(tmp_path: Path) -> None:
    """The metrics come from the frame arrays whether or not the records are built."""
    need_c()
    opts = _opts(tmp_path, scenario=parse(HOLD), trace_name=None)
    kept = engines.simulate(opts, "kernel")
    lean = engines.simulate(opts, "kernel", keep_records=False)
    assert lean.records == [] and len(kept.records) == kept.metrics["frames_logged"]
    strip = {"wall_time_s", "realtime_factor"}
    assert {k: v for k, v in lean.metrics.items() if k not in strip} == {
        k: v for k, v in kept.metrics.items() if k not in strip
    }
