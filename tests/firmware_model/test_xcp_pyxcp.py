"""pyxcp (the real library) against the firmware's XCP slave over an in-process bus (both kinds)."""

from __future__ import annotations

import itertools
import struct
import threading
from collections.abc import Callable, Iterator

import can
import pytest

from firmware_model.calibration import FAULT_COMMIT_REJECTED, Calibration, Rule
from firmware_model.params import CAL_BASE_ADDR, CAL_SIZE, PARAM_BY_NAME, PARAMS, Params
from firmware_model.xcp_slave import XcpSlave
from host import gains
from host.gains.lock import MasterBusy
from host.nodes.xcp_adapter import XcpAdapter

Q16 = 1 << 16
TIMEOUT = 1.0
"""s, pyxcp response timeout where every answer comes: the slave answers in well under 1 ms
here, but a loaded machine stalled its thread past 0.1 s (a retried command then took the
late answer of the one before, and the test failed on a bench that had worked)."""
LOSS_TIMEOUT = 0.1
"""s, where answers are lost on purpose (each costs a timeout) or come late by design."""
_channels = itertools.count()


class LossyBus:
    """The adapter's bus, dropping the slave's responses a test chooses (lost frames)."""

    def __init__(self, bus: can.BusABC, drop: Callable[[can.Message, bytes], bool]) -> None:
        self._bus = bus
        self._drop = drop
        self._last_cmd = b""
        self.dropped = 0

    def set_filters(self, filters):  # noqa: ANN001
        self._bus.set_filters(filters)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self._bus.recv(timeout)
        if msg is not None:
            self._last_cmd = bytes(msg.data)
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._drop(msg, self._last_cmd):
            self.dropped += 1
            return
        self._bus.send(msg, timeout)

    def shutdown(self) -> None:
        self._bus.shutdown()

    def __getattr__(self, name: str):  # noqa: ANN204 - the rest of the bus, as it is
        return getattr(self._bus, name)


class LateDisconnectBus(LossyBus):
    """The adapter's bus, sending the answer to DISCONNECT ``late_s`` after the slave gave it:
    a slave a little slower than the master's next step (a real one over a real bus)."""

    def __init__(self, bus: can.BusABC, late_s: float) -> None:
        super().__init__(bus, lambda msg, cmd: False)
        self._late_s = late_s

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._last_cmd[:1] == b"\xfe":  # the answer to DISCONNECT
            threading.Timer(self._late_s, self._bus.send, (msg, timeout)).start()
            return
        self._bus.send(msg, timeout)


CASES = [("virtual", "model"), ("inprocess", "model"), ("inprocess", "c-twin")]
"""(transport, slave): the model's slave on both in-process transports; the model and the C
firmware's slave at once (tests/helpers/c_twin.py: every response and both pages compared)."""


@pytest.fixture(params=CASES, ids=[f"{t}-{s}" for t, s in CASES])
def case(request: pytest.FixtureRequest) -> tuple[str, str]:
    return request.param


@pytest.fixture
def interface(case: tuple[str, str]) -> str:
    return case[0]


@pytest.fixture
def channel(interface: str) -> tuple[str, str]:
    """(interface, channel) of a bus of the test's own."""
    return interface, f"xcp-test-{next(_channels)}"


@pytest.fixture
def cal(case: tuple[str, str]) -> Iterator[Calibration]:
    if case[1] == "model":
        yield Calibration()
        return
    from tests.helpers.c_twin import TwinCalibration

    twin = TwinCalibration()
    yield twin  # type: ignore[misc]
    assert twin.mismatches == []


def slave_of(cal: Calibration, *, locked: bool = True) -> XcpSlave:
    """The model's slave over a Calibration, the model's and the C's over a TwinCalibration."""
    if isinstance(cal, Calibration):
        return XcpSlave(cal, locked=locked)
    from tests.helpers.c_twin import TwinSlave

    return TwinSlave(cal, locked=locked)  # type: ignore[return-value]


@pytest.fixture
def host_bus(channel: tuple[str, str]) -> Iterator[can.BusABC]:
    bus = can.Bus(interface=channel[0], channel=channel[1])
    yield bus
    bus.shutdown()


def start(
    cal: Calibration, channel: tuple[str, str], *, drop=None, locked: bool = True
) -> XcpAdapter:
    bus: can.BusABC = can.Bus(interface=channel[0], channel=channel[1])
    if drop is not None:
        bus = LossyBus(bus, drop)  # type: ignore[assignment]
    adapter = XcpAdapter(slave_of(cal, locked=locked), bus)
    adapter.start()
    return adapter


@pytest.fixture
def slave(cal: Calibration, channel: tuple[str, str]) -> Iterator[XcpAdapter]:
    adapter = start(cal, channel)
    yield adapter
    adapter.stop()


def test_connect_and_read_every_parameter(slave, host_bus, cal) -> None:
    with gains.GainsClient(host_bus, timeout=TIMEOUT) as client:
        assert client.read_active() == cal.active() == Params()
        for p in PARAMS:
            raw = client.read(p.address, p.size)
            assert struct.unpack(p.fmt, raw)[0] == p.default_raw, p.name


def test_write_a_set_commit_tick_and_read_back(slave, host_bus, cal) -> None:
    changes = gains.parse_assignments(["ilc_m0=45.5", "ilc_m1=-30", "pid_kp=120", "u_max=11.5"])
    result = gains.push(host_bus, changes, tick=cal.take_commit, timeout=TIMEOUT)
    assert result.after == cal.active()
    assert cal.active().ilc_m0_q16 == round(45.5 * Q16)
    assert cal.active().u_max_mv == 11500
    assert sorted(result.written) == sorted(changes)
    assert result.status.applied == 1


def test_checksum_of_both_pages_matches_their_content(slave, host_bus, cal) -> None:
    with gains.GainsClient(host_bus, timeout=TIMEOUT) as client:
        assert client.checksum(0) == client.checksum(1)  # fresh session: working == active
        kp = PARAM_BY_NAME["pid_kp_q16"]
        client.write_working(gains.merged(client.read_active(), {kp.name: 7 * Q16}))
        assert client.checksum(0) != client.checksum(1)


def test_out_of_range_value_is_rejected_naming_parameter_and_range(slave, host_bus, cal) -> None:
    with pytest.raises(gains.GainsRejected) as info:
        gains.push(host_bus, {"fb_timeout_periods": 0}, tick=cal.take_commit, timeout=TIMEOUT)
    assert info.value.param == "fb_timeout_periods" and info.value.rule == Rule.RANGE
    assert "outside the table range [1, 50]" in str(info.value)
    assert cal.active() == Params()
    assert cal.fault_flags() & FAULT_COMMIT_REJECTED


def test_unstable_gains_are_rejected_with_the_eq52_rule(slave, host_bus, cal) -> None:
    cases = [
        ({"ilc_m0_q16": 0}, "ilc_m0_q16", Rule.RHO, "rho(I - MP)"),
        ({"ilc_m0_q16": 20000 * Q16, "ilc_m1_q16": 0}, "ilc_m0_q16", Rule.RHO, "10050 V/m"),
        ({"ilc_m0_q16": 10000 * Q16, "ilc_m1_q16": 20000 * Q16}, "ilc_m1_q16", Rule.SIGMA, "sigma"),
        ({"ilc_m0_q16": 61 * Q16}, "ilc_m0_q16", Rule.SATURATION, "u_max / 0.2 m = 60"),
    ]
    for changes, param, rule, text in cases:
        with pytest.raises(gains.GainsRejected) as info:
            gains.push(host_bus, changes, tick=cal.take_commit, timeout=TIMEOUT)
        assert (info.value.param, info.value.rule) == (param, rule)
        assert text in str(info.value)
        assert cal.active() == Params()


@pytest.mark.slow
def test_locked_write_is_rejected_without_the_key(slave, host_bus, cal) -> None:
    def wrong_key(seed: bytes) -> bytes:
        return bytes(4)

    with pytest.raises(gains.XcpCommError) as info:
        with gains.GainsClient(host_bus, timeout=TIMEOUT, key=wrong_key):
            pass
    assert info.value.error_code == 0x25  # ERR_ACCESS_LOCKED
    assert cal.read(1, 0, CAL_SIZE) == cal.read(0, 0, CAL_SIZE)


def test_download_without_unlock_answers_access_locked(slave, host_bus, cal, channel) -> None:
    from pyxcp.master import Master

    monitor = can.Bus(interface=channel[0], channel=channel[1])
    try:
        master = Master(
            "can",
            config=gains._pyxcp_config(TIMEOUT, lambda s: s),
            transport_layer_interface=host_bus,
        )
        with master:
            master.connect()
            master.setMta(PARAM_BY_NAME["pid_kp_q16"].address)
            with pytest.raises(Exception):  # noqa: B017 - pyxcp's error matrix type varies
                master.download(b"\x00\x00\x00\x00")
            master.disconnect()
        master.transport.listener.join()
        answers = []
        while (m := monitor.recv(0)) is not None:
            if m.arbitration_id == 0x7F1:
                answers.append(bytes(m.data))
        assert bytes([0xFE, 0x25]) in answers
        assert cal.active() == Params() and cal.read(1, 0, CAL_SIZE) == cal.read(0, 0, CAL_SIZE)
    finally:
        monitor.shutdown()


def test_lost_frames_mid_write_leave_the_active_set_intact(cal, channel, host_bus) -> None:
    # After the first DOWNLOAD every response is lost: pyxcp times out and retries, then gives up.
    state = {"cut": False}

    def drop(msg: can.Message, cmd: bytes) -> bool:
        if cmd[:1] == b"\xf0":
            state["cut"] = True
        return state["cut"]

    adapter = start(cal, channel, drop=drop)
    try:
        with pytest.raises(gains.XcpCommError):
            gains.push(
                host_bus,
                {"pid_kp_q16": 300 * Q16, "pid_ki_q16": 30 * Q16},
                tick=cal.take_commit,
                timeout=LOSS_TIMEOUT,
            )
        assert cal.take_commit() is None
        assert cal.active() == Params()
    finally:
        adapter.stop()


def test_disconnect_mid_write_leaves_the_active_set_intact(slave, host_bus, cal) -> None:
    kp = PARAM_BY_NAME["pid_kp_q16"]
    with gains.GainsClient(host_bus, timeout=TIMEOUT) as client:
        client._xcp("SET_MTA", client._master.setMta, kp.address)
        client._xcp("DOWNLOAD", client._master.download, struct.pack("<i", 999 * Q16))
    # the session ended with a half-written working page and no commit
    assert cal.take_commit() is None
    assert cal.active() == Params()
    # the next session starts from the active set: its commit carries none of the leftovers
    result = gains.push(host_bus, {"pid_ki_q16": 11 * Q16}, tick=cal.take_commit, timeout=TIMEOUT)
    assert result.after.pid_kp_q16 == Params().pid_kp_q16
    assert result.after.pid_ki_q16 == 11 * Q16


def test_repeated_download_after_a_lost_response_is_harmless(cal, channel, host_bus) -> None:
    # The response to the first DOWNLOAD is lost; pyxcp sends SYNCH, SET_MTA, DOWNLOAD again.
    state = {"downloads": 0, "dropped": False}

    def drop(msg: can.Message, cmd: bytes) -> bool:
        if cmd[:1] == b"\xf0":
            state["downloads"] += 1
            if not state["dropped"]:
                state["dropped"] = True
                return True
        return False

    adapter = start(cal, channel, drop=drop)
    try:
        target = {"pid_kp_q16": 321 * Q16}
        result = gains.push(host_bus, target, tick=cal.take_commit, timeout=LOSS_TIMEOUT)
        assert state["downloads"] == 2  # the slave saw the same DOWNLOAD twice
        expected = Params(**{**Params().as_dict(), **target})
        assert result.after == expected == cal.active()
    finally:
        adapter.stop()


def _ticking_firmware(cal: Calibration):  # noqa: ANN202
    """A firmware thread that ticks whenever a commit becomes pending (event-driven)."""
    import threading

    pending = threading.Event()
    stop = threading.Event()
    hooked = getattr(cal, "py", cal)  # the pages the slave calls (the model's, in a twin)
    original = hooked.request_commit

    def request_commit():  # noqa: ANN202
        res = original()
        pending.set()
        return res

    hooked.request_commit = request_commit  # type: ignore[method-assign]

    def firmware() -> None:
        while not stop.is_set():
            if pending.wait(0.05):
                pending.clear()
                cal.take_commit()

    t = threading.Thread(target=firmware)
    t.start()
    return stop, t


@pytest.mark.realtime
def test_realtime_push_waits_for_a_ticking_firmware(slave, host_bus, cal) -> None:
    stop, t = _ticking_firmware(cal)
    try:
        result = gains.push(host_bus, {"reenable_frames": 20}, timeout=TIMEOUT, apply_timeout=5)
        assert result.after.reenable_frames == 20 == cal.active().reenable_frames
    finally:
        stop.set()
        t.join()


def test_a_commit_no_tick_takes_is_withdrawn_and_the_failure_is_true(slave, host_bus, cal) -> None:
    """A push that reports failure must not leave a set behind that a later tick applies."""
    with pytest.raises(gains.VerifyError, match="still pending.*not applied .verified."):
        gains.push(host_bus, {"reenable_frames": 20}, timeout=TIMEOUT, apply_timeout=0.05)
    assert cal.active() == Params()
    cal.take_commit()  # the firmware ticks again later: the withdrawn set stays out
    assert cal.active() == Params()


@pytest.mark.parametrize("late_s", [0.005, 0.15], ids=["within-timeout", "past-timeout"])
def test_a_late_answer_to_disconnect_is_not_taken_for_the_next_sessions(
    cal, channel, host_bus, late_s
) -> None:
    """A push that settles over a new session (a commit no tick takes) on a slave whose
    DISCONNECT answer comes 5 ms late: the new session's CONNECT must not take it (found with
    the C twin's slower slave: every later answer was one out of step, and the read-back
    failed on ERR_ACCESS_LOCKED).  150 ms late, past the master's 100 ms timeout: a slave
    stalled longer than its master waits (the suite beside a CPU hog: the same failure, the
    outcome then unknown); the fresh session waits for a quiet bus first."""
    bus = LateDisconnectBus(can.Bus(interface=channel[0], channel=channel[1]), late_s=late_s)
    adapter = XcpAdapter(slave_of(cal), bus)  # type: ignore[arg-type]
    adapter.start()
    try:
        with pytest.raises(gains.VerifyError, match="still pending.*not applied .verified."):
            gains.push(host_bus, {"reenable_frames": 20}, timeout=LOSS_TIMEOUT, apply_timeout=0.05)
        assert gains.read_active(host_bus, timeout=LOSS_TIMEOUT) == Params()  # a session after it
    finally:
        adapter.stop()
    assert cal.active() == Params()


def test_store_writes_the_nvm_file(cal, channel, host_bus, tmp_path) -> None:
    from host.nodes.xcp_adapter import load_calibration

    path = tmp_path / "cal.nvm"
    adapter = XcpAdapter(
        slave_of(cal), can.Bus(interface=channel[0], channel=channel[1]), nvm_path=path
    )
    adapter.start()
    try:
        gains.push(
            host_bus, {"pid_kd_q16": 2 * Q16}, tick=cal.take_commit, timeout=TIMEOUT, store=True
        )
    finally:
        adapter.stop()
    assert load_calibration(path).active() == cal.active()
    assert load_calibration(path).active().pid_kd_q16 == 2 * Q16


def test_no_slave_gives_a_timeout_error(host_bus) -> None:
    with pytest.raises(gains.XcpCommError, match="no response"):
        gains.read_active(host_bus, timeout=0.05)


def test_image_base_address_is_the_table_one() -> None:
    assert PARAMS[0].address == CAL_BASE_ADDR


def test_a_write_into_the_padding_is_refused_and_later_pushes_still_verify(
    slave, host_bus, cal
) -> None:
    """Probe (issue 12, finding 3): padding written and committed, then every `gains set`
    failed with "working page read-back differs" until the firmware restarted."""
    with gains.GainsClient(host_bus, timeout=TIMEOUT) as client:
        client._xcp("SET_MTA", client._master.setMta, CAL_BASE_ADDR + 0x26)
        with pytest.raises(gains.XcpCommError, match="ERR_ACCESS_DENIED"):
            client._xcp("DOWNLOAD", client._master.download, b"\xaa\xbb")
        client._xcp("COPY_CAL_PAGE", client._master.copyCalPage, 0, 1, 0, 0)
    cal.take_commit()
    result = gains.push(host_bus, {"pid_kp_q16": 120 * Q16}, tick=cal.take_commit, timeout=TIMEOUT)
    assert result.after.pid_kp_q16 == 120 * Q16 == cal.active().pid_kp_q16


@pytest.mark.slow
def test_two_masters_at_once_one_is_told_busy_and_each_tells_the_truth(slave, channel, cal) -> None:
    """Probe (issue 12, finding 4): two `gains set` at once both failed, or one exited 2
    while its values were active; responses crossed between the masters."""
    import threading

    stop, fw = _ticking_firmware(cal)
    buses = [can.Bus(interface=channel[0], channel=channel[1]) for _ in range(2)]
    try:
        for round_ in range(5):
            kp = {"pid_kp_q16": (150 + round_) * Q16}
            ki = {"pid_ki_q16": (20 + round_) * Q16}
            outcome: dict[str, object] = {}
            barrier = threading.Barrier(2)

            def run(
                name: str,
                bus: can.BusABC,
                change: dict[str, int],
                barrier: threading.Barrier = barrier,
                outcome: dict[str, object] = outcome,
            ) -> None:
                barrier.wait()
                try:
                    outcome[name] = gains.push(bus, change, timeout=TIMEOUT, apply_timeout=2)
                except (OSError, ValueError) as exc:
                    outcome[name] = exc

            threads = [
                threading.Thread(target=run, args=("kp", buses[0], kp)),
                threading.Thread(target=run, args=("ki", buses[1], ki)),
            ]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            busy = [n for n, r in outcome.items() if isinstance(r, MasterBusy)]
            assert len(busy) == 1, outcome
            active = cal.active()
            for name, change in (("kp", kp), ("ki", ki)):
                ((param, raw),) = change.items()
                if name in busy:
                    assert getattr(active, param) != raw
                else:
                    assert isinstance(outcome[name], gains.PushResult), outcome[name]
                    assert getattr(active, param) == raw
    finally:
        stop.set()
        fw.join()
        for b in buses:
            b.shutdown()
