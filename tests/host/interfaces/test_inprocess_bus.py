"""The ``inprocess`` interface behaves as python-can's ``virtual`` does: every test runs on both.

Back-to-back tests in the manner of python-can's own ``test/back2back_test.py``:
the transport is a fixture parameter (tests/conftest.py), the behaviour is
what a python-can user observes.  The tests at the end are the in-process
bus's own: frames shared, not copied, and how it is reached.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from host.commands.cli import build_parser
from host.interfaces.busopts import bus_kwargs, open_bus
from host.interfaces.inprocess import InProcessBus
from tests.conftest import TRANSPORTS
from tests.helpers.hyp import heavy

_channels = itertools.count()
WAIT = 5.0  # s: a recv that must get a frame sent from another thread; returns at once


@pytest.fixture
def open_buses(interface: str) -> Iterator[Callable[..., can.BusABC]]:
    """``open_buses(**kwargs)`` opens a bus on the test's own channel; all shut at the end."""
    channel = f"b2b-{next(_channels)}"
    opened: list[can.BusABC] = []

    def open_one(**kwargs: object) -> can.BusABC:
        bus = can.Bus(interface=interface, channel=channel, **kwargs)
        opened.append(bus)
        return bus

    yield open_one
    for bus in opened:
        bus.shutdown()


def frame(can_id: int = 0x123, data: bytes = b"\x01\x02", **kwargs: object) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **kwargs)


def drain(bus: can.BusABC, timeout: float = 0.0) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=timeout)) is not None:
        out.append(msg)
    return out


def test_every_other_bus_receives_each_frame_in_order(open_buses) -> None:
    tx, rx1, rx2 = open_buses(), open_buses(), open_buses()
    for i in range(20):
        tx.send(frame(0x100 + i, bytes([i])))
    for rx in (rx1, rx2):
        got = drain(rx)
        assert [m.arbitration_id for m in got] == [0x100 + i for i in range(20)]
        assert [bytes(m.data) for m in got] == [bytes([i]) for i in range(20)]
        assert all(m.is_rx for m in got)
    assert tx.recv(timeout=0) is None  # no echo without receive_own_messages


def test_many_receivers_each_get_everything(open_buses) -> None:
    buses = [open_buses() for _ in range(6)]
    for i, bus in enumerate(buses):
        bus.send(frame(i))
    for i, bus in enumerate(buses):
        assert sorted(m.arbitration_id for m in drain(bus)) == [j for j in range(6) if j != i]


def test_receive_own_messages_echoes_as_transmitted(open_buses) -> None:
    tx = open_buses(receive_own_messages=True)
    rx = open_buses()
    tx.send(frame(0x42))
    echo, seen = tx.recv(timeout=0), rx.recv(timeout=0)
    assert echo is not None and seen is not None
    assert echo.arbitration_id == seen.arbitration_id == 0x42
    assert (echo.is_rx, seen.is_rx) == (False, True)


def test_channels_are_separate(interface: str, open_buses) -> None:
    tx = open_buses()
    other = can.Bus(interface=interface, channel=f"b2b-other-{next(_channels)}")
    try:
        tx.send(frame())
        assert other.recv(timeout=0) is None
    finally:
        other.shutdown()


def test_received_frames_carry_the_channel(open_buses) -> None:
    tx, rx = open_buses(), open_buses()
    tx.send(frame())
    msg = rx.recv(timeout=0)
    assert msg is not None and msg.channel == tx.channel_info.split()[-1]


def test_preserve_timestamps_keeps_the_senders_stamp(open_buses) -> None:
    tx, rx = open_buses(preserve_timestamps=True), open_buses()
    tx.send(frame(timestamp=12.345))
    msg = rx.recv(timeout=0)
    assert msg is not None and msg.timestamp == 12.345


def test_without_preserve_timestamps_send_stamps_the_wall_clock(open_buses) -> None:
    tx, rx = open_buses(), open_buses()
    before = time.time()
    tx.send(frame(timestamp=12.345))
    msg = rx.recv(timeout=0)
    assert msg is not None and before <= msg.timestamp <= time.time()


def test_filters_pass_only_matching_frames(open_buses) -> None:
    # python-can filters in recv(): with timeout=0 it would return None at the first frame
    # the filters reject, so this drain gives each recv a moment
    tx = open_buses()
    rx = open_buses(can_filters=[{"can_id": 0x110, "can_mask": 0x7F0, "extended": False}])
    for can_id in (0x100, 0x110, 0x115, 0x120):
        tx.send(frame(can_id))
    tx.send(can.Message(arbitration_id=0x111, is_extended_id=True))
    assert [m.arbitration_id for m in drain(rx, 0.02)] == [0x110, 0x115]
    rx.set_filters(None)
    tx.send(frame(0x120))
    assert [m.arbitration_id for m in drain(rx)] == [0x120]


def test_recv_times_out_with_none(open_buses) -> None:
    bus = open_buses()
    assert bus.recv(timeout=0) is None
    assert bus.recv(timeout=0.01) is None


def test_a_waiting_recv_gets_a_frame_sent_from_another_thread(open_buses) -> None:
    tx, rx = open_buses(), open_buses()
    got: list[can.Message | None] = []
    reader = threading.Thread(target=lambda: got.append(rx.recv(timeout=WAIT)))
    reader.start()
    tx.send(frame(0x7F0))
    reader.join(WAIT + 1.0)
    assert got and got[0] is not None and got[0].arbitration_id == 0x7F0


def test_concurrent_senders_lose_nothing(open_buses) -> None:
    rx = open_buses()
    senders = [open_buses() for _ in range(4)]
    n = 500

    def blast(bus: can.BusABC, base: int) -> None:
        for i in range(n):
            bus.send(frame(base, i.to_bytes(2, "little")))

    threads = [threading.Thread(target=blast, args=(b, 0x100 + k)) for k, b in enumerate(senders)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    got = drain(rx)
    assert len(got) == 4 * n
    for k in range(4):  # each sender's frames arrive in its order
        mine = [int.from_bytes(m.data, "little") for m in got if m.arbitration_id == 0x100 + k]
        assert mine == list(range(n))


def test_a_full_receive_queue_refuses_but_others_still_receive(open_buses) -> None:
    tx, small, big = open_buses(), open_buses(rx_queue_size=2), open_buses()
    tx.send(frame(1), timeout=0)
    tx.send(frame(2), timeout=0)
    with pytest.raises(can.CanOperationError):
        tx.send(frame(3), timeout=0)
    assert [m.arbitration_id for m in drain(small)] == [1, 2]
    assert [m.arbitration_id for m in drain(big)] == [1, 2, 3]


def test_a_shut_down_bus_refuses_send_and_recv(open_buses) -> None:
    bus = open_buses()
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.send(frame())
    with pytest.raises(can.CanOperationError):
        bus.recv(timeout=0)
    bus.shutdown()  # twice is harmless


def test_a_shut_down_bus_leaves_the_channel(open_buses) -> None:
    tx, gone, stays = open_buses(), open_buses(), open_buses()
    gone.shutdown()
    tx.send(frame())  # no error: the closed bus is not a recipient any more
    assert stays.recv(timeout=0) is not None


@pytest.mark.slow
def test_shutdown_ends_a_recv_waiting_in_another_thread(open_buses) -> None:
    bus = open_buses()
    ended = threading.Event()

    def wait() -> None:
        try:
            bus.recv(timeout=1.0)
        except can.CanOperationError:
            pass
        ended.set()

    reader = threading.Thread(target=wait)
    reader.start()
    bus.shutdown()
    reader.join(WAIT)
    assert ended.is_set()


def test_bus_state_is_active_and_not_settable(open_buses) -> None:
    bus = open_buses()
    assert bus.state == can.BusState.ACTIVE
    with pytest.raises(NotImplementedError):
        bus.state = can.BusState.PASSIVE


def test_protocol_is_reported(open_buses) -> None:
    assert open_buses().protocol == can.CanProtocol.CAN_20
    assert open_buses(protocol=can.CanProtocol.CAN_FD).protocol == can.CanProtocol.CAN_FD


def test_context_manager_shuts_down(interface: str) -> None:
    with can.Bus(interface=interface, channel=f"b2b-{next(_channels)}") as bus:
        pass
    with pytest.raises(can.CanOperationError):
        bus.send(frame())


def test_notifier_and_reader_deliver_like_a_listener(open_buses) -> None:
    tx, rx = open_buses(), open_buses()
    reader = can.BufferedReader()
    notifier = can.Notifier(rx, [reader], timeout=0.05)
    try:
        for i in range(5):
            tx.send(frame(0x200 + i))
        got = [reader.get_message(WAIT) for _ in range(5)]
    finally:
        notifier.stop()
    assert [m.arbitration_id for m in got if m is not None] == [0x200 + i for i in range(5)]


def test_periodic_send_delivers_each_modification(open_buses) -> None:
    tx, rx = open_buses(), open_buses()
    counter = itertools.count()

    def bump(msg: can.Message) -> None:
        msg.data[0] = next(counter) & 0xFF

    task = tx.send_periodic(frame(0x300, b"\x00"), period=0.001, modifier_callback=bump)
    try:
        got = [rx.recv(timeout=WAIT) for _ in range(10)]
    finally:
        task.stop()
    values = [m.data[0] for m in got if m is not None]
    assert len(values) == 10
    assert values == sorted(values) and len(set(values)) == 10  # none changed after delivery


@given(
    st.lists(
        st.tuples(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8)),
        min_size=1,
        max_size=30,
    )
)
@heavy
@pytest.mark.parametrize("interface", TRANSPORTS)
def test_any_frames_arrive_unchanged(interface: str, frames: list[tuple[int, bytes]]) -> None:
    channel = f"b2b-h-{next(_channels)}"
    with can.Bus(interface=interface, channel=channel) as tx:
        with can.Bus(interface=interface, channel=channel) as rx:
            for can_id, data in frames:
                tx.send(frame(can_id, data))
            got = drain(rx)
    assert [(m.arbitration_id, bytes(m.data), m.dlc) for m in got] == [
        (i, d, len(d)) for i, d in frames
    ]


# ---------------------------------------------------------------- inprocess only
def test_inprocess_shares_the_sent_frame_itself() -> None:
    with (
        can.Bus(interface="inprocess", channel="share") as tx,
        can.Bus(interface="inprocess", channel="share") as a,
        can.Bus(interface="inprocess", channel="share") as b,
    ):
        msg = frame()
        tx.send(msg)
        assert a.recv(timeout=0) is msg
        assert b.recv(timeout=0) is msg


def test_inprocess_is_reached_by_name_options_and_configuration(monkeypatch) -> None:
    args = build_parser().parse_args(["gains", "get", "-i", "inprocess", "-c", "cfg"])
    with open_bus(bus_kwargs(args)) as bus:
        assert isinstance(bus, InProcessBus)
    monkeypatch.setenv("CAN_INTERFACE", "inprocess")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    with can.Bus() as bus:
        assert isinstance(bus, InProcessBus) and bus.channel_id == "from-env"
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.setenv("CAN_INTERFACE_BENCH", "inprocess")
    monkeypatch.setenv("CAN_CHANNEL_BENCH", "from-context")
    with can.Bus(config_context="BENCH") as bus:
        assert isinstance(bus, InProcessBus) and bus.channel_id == "from-context"


def test_inprocess_lists_its_channels_in_use() -> None:
    with can.Bus(interface="inprocess", channel="listed"):
        configs = can.detect_available_configs(interfaces=["inprocess"])
    assert {"interface": "inprocess", "channel": "listed"} in configs
    assert len(configs) >= 2  # and one unused channel
