"""``peers`` (host/interfaces/peers.py): buses of one machine on Unix datagram sockets, no relay.

The buses here live in one test process (each its own socket, exactly as across processes);
the process runs are in tests/host/bench/test_processes.py and benchmarks/realtime.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from host.base.errors import UsageError
from host.interfaces.peers import FRAME, PeersBus, decode, encode


@pytest.fixture
def channel(tmp_path: Path) -> str:
    return str(tmp_path / "bench")


def _msg(i: int, **kw) -> can.Message:  # noqa: ANN003
    return can.Message(arbitration_id=0x100 + i, data=bytes([i, i + 1]), is_extended_id=False, **kw)


def test_every_other_member_receives_each_frame_in_its_senders_order(channel: str) -> None:
    a, b, c = (PeersBus(channel) for _ in range(3))
    try:
        for i in range(20):
            a.send(_msg(i))
        for bus in (b, c):
            got = [bus.recv(timeout=2.0) for _ in range(20)]
            assert [m.arbitration_id for m in got if m] == [0x100 + i for i in range(20)]
        assert a.recv(timeout=0.0) is None  # not its own, unless asked
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_a_frame_keeps_the_time_it_entered_the_bus(channel: str) -> None:
    a, b = PeersBus(channel), PeersBus(channel)
    try:
        sent = _msg(1)
        a.send(sent)
        got = b.recv(timeout=2.0)
        assert got is not None and got.timestamp == sent.timestamp and got.is_rx
    finally:
        a.shutdown()
        b.shutdown()


def test_own_messages_come_back_when_asked(channel: str) -> None:
    a = PeersBus(channel, receive_own_messages=True)
    try:
        a.send(_msg(3))
        echo = a.recv(timeout=1.0)
        assert echo is not None and echo.arbitration_id == 0x103 and not echo.is_rx
    finally:
        a.shutdown()


def test_a_member_that_joins_later_receives_from_then_on(channel: str) -> None:
    a, b = PeersBus(channel), PeersBus(channel)
    try:
        a.send(_msg(1))
        late = PeersBus(channel)
        try:
            a.send(_msg(2))
            got = late.recv(timeout=2.0)
            assert got is not None and got.arbitration_id == 0x102
            assert late.recv(timeout=0.0) is None
        finally:
            late.shutdown()
    finally:
        a.shutdown()
        b.shutdown()


def test_a_dead_members_entry_is_removed_and_a_shut_down_bus_removes_its_own(
    channel: str,
) -> None:
    a = PeersBus(channel)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that is gone: as after a SIGKILL
    entry = Path(channel) / f"{dead.pid}-0-9.peer"
    entry.touch()
    try:
        a.send(_msg(1))
        assert not entry.exists()
    finally:
        a.shutdown()
    assert os.listdir(channel) == []
    with pytest.raises(can.CanOperationError):
        a.send(_msg(2))


def test_a_receiver_that_never_reads_never_blocks_the_sender(channel: str) -> None:
    a, idle, b = PeersBus(channel), PeersBus(channel), PeersBus(channel)
    try:
        for i in range(20_000):  # far more than a receive buffer holds
            a.send(_msg(i % 200))
            if i < 100:
                assert b.recv(timeout=2.0) is not None  # and a reading member gets its frames
    finally:
        for bus in (a, idle, b):
            bus.shutdown()


def test_a_receive_without_frames_waits_its_timeout_and_returns_none(channel: str) -> None:
    a = PeersBus(channel)
    try:
        assert a.recv(timeout=0.05) is None
    finally:
        a.shutdown()


def test_a_channel_is_required() -> None:
    with pytest.raises(UsageError, match="directory"):
        PeersBus(None)


@given(
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=64),
    st.booleans(),
    st.floats(0, 4e9, allow_nan=False),
)
def test_a_frame_round_trips_through_one_datagram(
    can_id: int, data: bytes, extended: bool, t: float
) -> None:
    fd = len(data) > 8
    msg = can.Message(
        timestamp=t,
        arbitration_id=can_id if extended else can_id & 0x7FF,
        is_extended_id=extended,
        is_fd=fd,
        data=data,
    )
    raw = encode(msg)
    assert len(raw) == FRAME.size
    back = decode(raw, "x")
    assert back.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)
    assert back.timestamp == t
