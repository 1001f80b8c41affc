"""The UDP stream: one flat JSON object per tick on 127.0.0.1, as PlotJuggler's UDP server reads."""

from __future__ import annotations

import json
import math
import socket
from collections.abc import Iterator

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from host.base.errors import UsageError
from host.live.stream import STREAM_IDS, TickDecoder
from host.live.udp import MAX_DATAGRAM, UdpStream, encode
from tests.helpers.hyp import light


@pytest.fixture
def listener() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5.0)  # bounds a hang only: the datagram is on the loopback at once
    yield s
    s.close()


def test_each_sample_is_one_datagram_of_flat_json(listener: socket.socket) -> None:
    stream = UdpStream(listener.getsockname()[1])
    try:
        stream.send([{"timestamp": 0.01, "tick": 1.0, "PLANT_FEEDBACK.RodPosition": 0.1},
                     {"timestamp": 0.02, "tick": 2.0, "bench.Error": -0.001}])  # fmt: skip
        got = [json.loads(listener.recv(MAX_DATAGRAM)) for _ in range(2)]
    finally:
        stream.close()
    assert got == [
        {"timestamp": 0.01, "tick": 1, "PLANT_FEEDBACK.RodPosition": 0.1},
        {"timestamp": 0.02, "tick": 2, "bench.Error": -0.001},
    ]
    assert stream.sent == 2 and stream.dropped == 0


@given(values=st.dictionaries(st.text(min_size=1, max_size=20), st.floats(allow_infinity=False)))
@light
def test_nan_is_left_out_and_every_value_is_a_number(values: dict[str, float]) -> None:
    body = json.loads(encode({"timestamp": 1.0, **values}))
    assert all(not math.isnan(v) for v in body.values())
    assert set(body) == {"timestamp", *(k for k, v in values.items() if not math.isnan(v))}


def test_a_whole_tick_fits_plotjugglers_datagram() -> None:
    """Every signal of every decoded frame at once, with DAQ variables beside, < 2048 bytes."""
    sample: dict[str, float] = {"timestamp": 3599.99, "tick": 359999.0, "bench.Error": -0.123456789}
    for frame_id in STREAM_IDS:
        frame = TickDecoder()._frames[frame_id]
        sample.update({k: -123456.789012345 for k in frame.keys})
    sample.update({f"daq.variable_{i}_uv": 1.0 / 3 for i in range(8)})
    assert len(encode(sample)) < MAX_DATAGRAM


def test_nobody_listening_costs_nothing_and_is_not_an_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # free again once closed: nobody listens there
    stream = UdpStream(port)
    try:
        stream.send([{"timestamp": 0.0}] * 100)
    finally:
        stream.close()
    assert stream.sent + stream.dropped == 100


@pytest.mark.parametrize("port", [0, 70000])
def test_a_port_out_of_range_is_refused_in_one_line(port: int) -> None:
    with pytest.raises(UsageError, match="--udp: port must be 1..65535"):
        UdpStream(port)


def test_the_stream_goes_to_the_loopback_only() -> None:
    stream = UdpStream(9870)
    stream.close()
    assert stream.address == ("127.0.0.1", 9870)
    assert dbc.PLANT_FEEDBACK_ID in STREAM_IDS
