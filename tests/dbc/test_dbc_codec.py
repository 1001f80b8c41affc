"""dbc.codec: the precomputed layouts encode and decode exactly as cantools does."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from dbc.codec import EncodeError, codec
from tests.helpers.hyp import light

MESSAGES = [m for m in dbc.load().messages if not m.is_multiplexed()]
"""Every frame the codec serves (multiplexed frames go through cantools itself)."""


def _raw_values(message, draw):  # noqa: ANN001, ANN202
    out = {}
    for s in message.signals:
        lo, hi = (
            (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1)
            if s.is_signed
            else (0, (1 << s.length) - 1)
        )
        out[s.name] = draw(st.integers(lo, hi))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
@light
@given(data=st.data())
def test_raw_pack_and_unpack_equal_cantools(message, data) -> None:  # noqa: ANN001
    raw = _raw_values(message, data.draw)
    c = codec(message.frame_id)
    packed = c.encode_raw(raw)
    assert packed == message.encode(raw, scaling=False, strict=False)
    assert c.decode_raw(packed) == message.decode(packed, scaling=False, decode_choices=False)
    assert c.decode(packed) == message.decode(packed, decode_choices=False)


@pytest.mark.slow
@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
@light
@given(data=st.data())
def test_physical_encode_equals_cantools_strict(message, data) -> None:  # noqa: ANN001
    values = {}
    for s in message.signals:
        lo = s.minimum if s.minimum is not None else 0
        hi = s.maximum if s.maximum is not None else (1 << min(s.length, 52)) - 1
        pad = (hi - lo) * 0.05 + abs(s.scale)
        if s.scale == 1 and s.offset == 0 and data.draw(st.booleans()):
            values[s.name] = data.draw(st.integers(math.ceil(lo - pad), math.floor(hi + pad)))
        else:
            values[s.name] = data.draw(st.floats(lo - pad, hi + pad, allow_nan=False))
    c = codec(message.frame_id)
    try:
        want = message.encode(values, strict=True)
    except Exception:  # noqa: BLE001 - any refusal of cantools' must be ours too
        with pytest.raises(EncodeError):
            c.encode(values, strict=True)
        return
    assert c.encode(values, strict=True) == want


def test_strict_encode_names_the_missing_signal() -> None:
    c = codec(dbc.VALVE_COMMAND_ID)
    with pytest.raises(EncodeError, match="missing"):
        c.encode({"Crc": 0, "AliveCounter": 0})
    with pytest.raises(EncodeError, match="ValveVoltage"):
        c.encode({"Crc": 0, "AliveCounter": 0, "ExcitationApplied": 0, "ValveVoltage": 12.5})


def test_limits_are_the_dbc_ranges() -> None:
    assert codec(dbc.VALVE_COMMAND_ID).limits("ValveVoltage") == (-12, 12)
    assert codec(dbc.PLANT_FEEDBACK_ID).limits("RodPosition") == (-0.001, 0.201)


def _physical_value(s, draw):  # noqa: ANN001, ANN202
    lo = s.minimum if s.minimum is not None else 0
    hi = s.maximum if s.maximum is not None else (1 << min(s.length, 52)) - 1
    if s.scale == 1 and s.offset == 0 and draw(st.booleans()):
        return draw(st.integers(math.ceil(lo), math.floor(hi)))
    return draw(st.floats(lo, min(hi, 2.0**52), allow_nan=False))  # exact for a 64-bit field


@pytest.mark.slow
@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
@light
@given(data=st.data())
def test_packer_and_unpacker_equal_cantools(message, data) -> None:  # noqa: ANN001
    names = data.draw(st.permutations([s.name for s in message.signals]))
    names = names[: data.draw(st.integers(1, len(names)))]
    values = [_physical_value(message.get_signal_by_name(n), data.draw) for n in names]
    everything = {s.name: s.offset for s in message.signals}  # raw 0 where not named
    everything.update(zip(names, values, strict=True))
    want = message.encode(everything, strict=False)
    c = codec(message.frame_id)
    packed = c.packer(names)(*values)
    assert isinstance(packed, bytearray) and bytes(packed) == want
    decoded = message.decode(want, decode_choices=False)
    assert c.unpacker(names)(want) == tuple(decoded[n] for n in names)


def test_packer_refuses_unknown_or_repeated_signals() -> None:
    c = codec(dbc.SETPOINT_ID)
    with pytest.raises(KeyError, match="Speed"):
        c.packer(["PositionSetpoint", "Speed"])
    with pytest.raises(KeyError, match="repeated"):
        c.unpacker(["Enable", "Enable"])


def test_generated_functions_are_made_once() -> None:
    c = codec(dbc.PLANT_FEEDBACK_ID)
    assert c.packer(["RodPosition"]) is c.packer(("RodPosition",))


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
@given(frames=st.lists(st.binary(min_size=8, max_size=8), min_size=1, max_size=20))
@light
def test_column_unpacker_gives_the_unpackers_values_and_types(message, frames) -> None:  # noqa: ANN001
    """Many frames at once (the metrics' arrays) give what the unpacker gives one by one."""
    c = codec(message.frame_id)
    names = c.signals
    words = np.frombuffer(b"".join(frames), "<u8")
    columns = c.column_unpacker(names)(words)
    for i, frame in enumerate(frames):
        got = tuple(col[i].item() for col in columns)
        want = c.unpacker(names)(frame[: c.length])
        assert got == want
        assert [type(v) for v in got] == [type(v) for v in want]
