"""The C firmware beside the Python model, step for step: what the bit-exact tests drive.

:func:`need_c` is how a test asks for the C twin: it skips (with the reason, one
line) only where this machine has no C compiler, and fails where a compiler is
here but the twin was not built, so a broken build is never a silent skip.

:class:`NodeTwin` runs a Python :class:`~firmware_model.node.FirmwareNode` and a
:class:`~firmware_c.binding.CFirmwareNode` on the same frames, commits and runtime
calls and asserts after every tick that every frame sent, the node's state and
counters, the learning ILC's stored trial and the calibration's status block
are equal.  :class:`RandomBench` makes the frames: a lock-step bench's traffic
with every kind of fault the node checks for (CRC, length, alive counter
repeats and jumps, out-of-range values, position jumps, lost and stale frames,
foreign ids, excitation beyond its limit), commits of valid and invalid sets,
overruns and timing figures.  benchmarks/firmware_c.py runs it for 10^6 ticks.
"""

from __future__ import annotations

import random
import threading
from collections.abc import Callable
from typing import Any

import pytest

from firmware_model import codec, e2e
from firmware_model.calibration import Calibration
from firmware_model.hal import CanFrame, MemoryDriver
from firmware_model.node import FirmwareNode
from firmware_model.params import PARAMS, Params, pack_image


def need_c() -> Any:
    """firmware_c.binding with the C built; skip where there is no compiler, fail otherwise."""
    from firmware_c import binding as firmware_c

    if firmware_c.available():
        return firmware_c
    why = firmware_c.unavailable_reason()
    if firmware_c.compiler() is None:
        pytest.skip(f"no C compiler here: {why}")
    pytest.fail(f"a C compiler is here ({firmware_c.compiler()}) but {why}")


SNAPSHOT = (
    "state",
    "active_controller",
    "fault_flags",
    "rejections",
    "rejected_total",
    "timeout_count",
    "overrun_count",
    "u_mv",
    "u_uv",
    "e_um",
    "ticks",
    "ignored_frames",
    "pos_um",
    "sp_um",
    "enable",
    "select",
    "valid_run",
    "fb_age",
    "sp_age",
    "tx_failures",
)


def snapshot(node: Any) -> dict[str, Any]:
    """What a node shows of itself (FirmwareNode's readable attributes), learning counts too."""
    out = {k: getattr(node, k) for k in SNAPSHOT}
    out["rejections"] = list(out["rejections"])
    lilc = node.lilc
    out["lilc"] = (lilc.trials, lilc.updates, lilc.frozen, lilc.idx, lilc.trial_frozen)
    out["params"] = node.params
    return out


def stored_trial(node: Any) -> tuple[bytes, bytes]:
    """The learning ILC's buffers as bytes (uff, e), either implementation."""
    if isinstance(node, FirmwareNode):
        return node.lilc.uff.tobytes(), node.lilc.ebuf.tobytes()
    return node.lilc.buffers()


class NodeTwin:
    """A Python node and a C node fed alike; every tick checked equal (AssertionError)."""

    def __init__(self, params: Params | None = None, *, timing: bool | None = None) -> None:
        fc = need_c()
        self.py_cal = Calibration(params)
        self.c_cal = fc.CCalibration(params)
        self.py_drv = MemoryDriver()
        self.c_drv = MemoryDriver()
        self.py = FirmwareNode(self.py_drv, params, self.py_cal)
        self.c = fc.CFirmwareNode(self.c_drv, params, self.c_cal)
        if timing is not None:
            self.py.enable_timing(trigger_frame=timing)
            self.c.enable_timing(trigger_frame=timing)
        self.ticks = 0
        self.check()

    def tick(self, frames: list[CanFrame], new_period: bool = True) -> list[CanFrame]:
        self.py_drv.rx.extend(frames)
        self.c_drv.rx.extend(frames)
        self.py.tick(new_period)
        self.c.tick(new_period)
        self.ticks += 1
        py_tx, self.py_drv.tx = self.py_drv.tx, []
        c_tx, self.c_drv.tx = self.c_drv.tx, []
        assert c_tx == py_tx, f"tick {self.ticks}: frames sent differ"
        self.check()
        return py_tx

    def check(self) -> None:
        assert snapshot(self.c) == snapshot(self.py), f"tick {self.ticks}: node state differs"
        assert self.c_cal.status_image() == self.py_cal.status_image()
        assert stored_trial(self.c) == stored_trial(self.py), f"tick {self.ticks}: stored trial"

    def commit(self, image: bytes) -> None:
        """Write a whole working page and request its commit, on both."""
        for cal in (self.py_cal, self.c_cal):
            cal.reset_working()
            write_image(cal, image)
        assert self.c_cal.request_commit() == self.py_cal.request_commit()

    def note_overrun(self) -> None:
        self.py.note_overrun()
        self.c.note_overrun()

    def note_timing(self, late_us: int, reply_us: int) -> None:
        self.py.note_timing(late_us, reply_us)
        self.c.note_timing(late_us, reply_us)


def write_image(cal: Any, image: bytes) -> None:
    """A whole working page into ``cal``, parameter by parameter (the padding is not writable)."""
    for p in PARAMS:
        cal.write_working(p.offset, image[p.offset : p.offset + p.size])


# ------------------------------------------------------------------ random traffic
def random_params(rng: random.Random) -> Params:
    """Mostly the defaults, some rows anywhere in their range; short learning trials."""
    raw = {}
    for p in PARAMS:
        if rng.random() < 0.25:
            raw[p.name] = rng.randint(p.min_raw, p.max_raw)
    raw["lilc_trial_len"] = rng.choice([2, 3, 7, 20, 40])
    if rng.random() < 0.5:
        raw["lilc_lp_q16"] = rng.randint(-600 << 16, 900 << 16)
    return Params(**raw)


def random_valid_params(rng: random.Random) -> Params:
    """:func:`random_params` until the commit validation passes (a set a node can boot on)."""
    from firmware_model.calibration import validate

    while True:
        params = random_params(rng)
        if validate(params) is None:
            return params


def _protected(frame_id: int, payload: bytes, counter: int) -> bytes:
    data = bytearray(payload)
    e2e.protect(frame_id, data, counter)
    return bytes(data)


class RandomBench:
    """Seeded lock-step traffic with faults for a :class:`NodeTwin` (one frame list per tick).

    The rod integrates the node's own valve command (1 mV moves it 0.05 um per period,
    plus noise), so the loop closes and the learning ILC's trials can be clean; the
    setpoint repeats a small ramp every trial (TrialStart at the node's trial length);
    the host re-arms a node in SAFE (Enable low, then high), as the bench's host does.
    ``fault_rate`` sets how often each fault is injected: broken, short and long frames,
    counters repeated or jumping, lost, doubled and reordered frames, out-of-range and
    implausible values, foreign ids, and issue 12's hostile input: old frames replayed,
    a period's frames held back and delivered with a later one's (a burst), and a
    second payload under a feedback frame's counter.
    """

    def __init__(self, rng: random.Random, *, fault_rate: float = 0.05, trial_len: int = 7) -> None:
        self.rng = rng
        self.fault = fault_rate
        self.pos_um = rng.randint(0, 200_000)
        self.base_um = rng.randint(10_000, 190_000)
        self.select = rng.choice([0, 0, 1, 2, 2, 2, 3, 4])
        self.enable = 1
        self.c_fb = rng.randrange(16)
        self.c_sp = rng.randrange(16)
        self.c_exc = rng.randrange(16)
        self.k = 0
        self.trial_len = trial_len
        self.exciting = False
        self.u_mv = 0
        self.timing_frames = 0
        self.same_period_ticks = 0
        self.node_state = 0
        self.history: list[CanFrame] = []  # the last frames sent, for replays
        self.held: list[CanFrame] = []  # frames held back, delivered with a later period's

    def _counter(self, c: int) -> int:
        if self.rng.random() < self.fault:
            return (c + self.rng.choice([0, 0, 2, 3, 4, 9])) & 0xF  # repeat or jump
        return (c + 1) & 0xF

    def _corrupt(self, data: bytes) -> bytes:
        r = self.rng.random()
        if r < self.fault / 3:
            return bytes([data[0] ^ (1 << self.rng.randrange(8))]) + data[1:]  # CRC
        if r < self.fault / 2:
            return data[: self.rng.randrange(len(data))]  # short
        if r < self.fault * 0.6:
            return data + b"\x00" * self.rng.randint(1, 56)  # long (an FD-sized payload)
        return data

    def feedback(self) -> CanFrame:
        rng = self.rng
        if rng.random() < self.fault:
            self.pos_um = rng.randint(-1000, 201_000)  # a jump (rate check)
        else:
            step = self.u_mv // 20 + rng.randint(-30, 30)
            self.pos_um = max(-1000, min(201_000, self.pos_um + step))
        raw = self.pos_um + codec.POSITION_OFFSET_UM
        pa = rng.randint(0, 16_383 if rng.random() < self.fault else 16_000)
        pb = rng.randint(0, 16_000)
        if rng.random() < self.fault / 4:
            raw = rng.randint(202_001, 0xFFFFF)  # out of range
        self.c_fb = self._counter(self.c_fb)
        vt = 1 if rng.random() < self.fault / 2 else 0
        msg = codec.PlantFeedback(0, self.c_fb, vt, rng.randrange(2), raw, pa, pb)
        data = _protected(codec.PLANT_FEEDBACK_FRAME_ID, codec.plant_feedback_pack(msg), self.c_fb)
        return CanFrame(codec.PLANT_FEEDBACK_FRAME_ID, self._corrupt(data))

    def setpoint(self) -> CanFrame:
        rng = self.rng
        if rng.random() < 0.001 + self.fault / 20:
            self.base_um = rng.randint(10_000, 190_000)
        if rng.random() < 0.002 + self.fault / 10:
            self.enable ^= 1
        if self.node_state == 3:  # SAFE: the host re-arms (Enable low, then high in READY)
            self.enable = 0
        elif self.node_state == 1 and self.enable == 0 and rng.random() < 0.5:
            self.enable = 1
        if rng.random() < 0.002 + self.fault / 10:
            self.select = rng.randrange(5)
        select = rng.randint(5, 15) if rng.random() < self.fault / 4 else self.select
        phase = self.k % self.trial_len
        sp_raw = self.base_um + 3000 * phase // self.trial_len + codec.POSITION_OFFSET_UM
        if rng.random() < self.fault / 4:
            sp_raw = rng.randint(202_001, 0xFFFFF)
        trial = 1 if phase == 0 else 0
        self.c_sp = self._counter(self.c_sp)
        msg = codec.Setpoint(0, self.c_sp, self.enable, trial, select, sp_raw)
        data = _protected(codec.SETPOINT_FRAME_ID, codec.setpoint_pack(msg), self.c_sp)
        return CanFrame(codec.SETPOINT_FRAME_ID, self._corrupt(data))

    def excitation(self) -> CanFrame:
        rng = self.rng
        mv = rng.randint(-7000, 7000) if rng.random() > self.fault else rng.randint(-32768, 32767)
        self.c_exc = self._counter(self.c_exc)
        data = _protected(
            codec.EXCITATION_FRAME_ID,
            codec.excitation_pack(codec.Excitation(0, self.c_exc, mv)),
            self.c_exc,
        )
        return CanFrame(codec.EXCITATION_FRAME_ID, self._corrupt(data))

    def frames(self) -> list[CanFrame]:
        """One tick's frames, oldest first."""
        rng = self.rng
        out = []
        if rng.random() > self.fault / 2:
            out.append(self.setpoint())
        if rng.random() < 0.005:
            self.exciting = not self.exciting
        if self.exciting:
            out.append(self.excitation())
        r = rng.random()
        n_fb = 0 if r < self.fault / 2 else 2 if r < self.fault else 1  # lost, doubled feedback
        out += [self.feedback() for _ in range(n_fb)]
        if n_fb and rng.random() < self.fault / 4:  # another payload under the same counter
            twin = bytearray(out[-1].data)
            if len(twin) == codec.PLANT_FEEDBACK_LENGTH:
                twin[4] ^= 1 << rng.randrange(8)
                e2e.protect(codec.PLANT_FEEDBACK_FRAME_ID, twin, twin[1] & 0xF)
                out.append(CanFrame(codec.PLANT_FEEDBACK_FRAME_ID, bytes(twin)))
        self.history = (self.history + out)[-48:]
        if rng.random() < self.fault:
            out.append(CanFrame(rng.choice([0x7F0, 0x140, 0x141, 0x555]), bytes(8)))
        if self.history and rng.random() < self.fault / 2:  # a replay of an old frame
            out.append(rng.choice(self.history))
        if rng.random() < self.fault:
            rng.shuffle(out)
        if rng.random() < self.fault / 3:  # held back: none this period, a burst later
            self.held += out
            out = []
        elif self.held:
            out, self.held = self.held + out, []
        self.k += 1
        return out

    def maybe_commit(self, twin: NodeTwin) -> None:
        """Now and then a commit: a random set (valid or not), or a valid set's bit flip."""
        rng = self.rng
        r = rng.random()
        if r < 0.002:
            twin.commit(bytes(pack_image(random_params(rng))))
        elif r < 0.003:
            img = bytearray(twin.py_cal.read(0, 0, len(pack_image(Params()))))
            img[rng.randrange(len(img))] ^= 1 << rng.randrange(8)
            twin.commit(bytes(img))

    def run(self, twin: NodeTwin, ticks: int) -> None:
        rng = self.rng
        for _ in range(ticks):
            self.maybe_commit(twin)
            if rng.random() < self.fault / 5:
                twin.note_overrun()
            twin.note_timing(rng.randint(-500, 20_000), rng.randint(0, 12_000))
            self.trial_len = max(2, twin.py.lilc.n)
            sent = twin.tick(self.frames())
            if rng.random() < self.fault / 2:  # a second tick in the period: a late position
                late = [self.feedback()] if rng.random() < 0.8 else []
                again = twin.tick(late, new_period=False)
                cyclic = (codec.VALVE_COMMAND_FRAME_ID, codec.CONTROLLER_STATUS_FRAME_ID)
                assert not [f for f in again if f.can_id in cyclic]  # not twice in a period
                sent += again  # CONTROLLER_TIMING may close with this tick
                self.same_period_ticks += 1
            for f in sent:
                if f.can_id == codec.VALVE_COMMAND_FRAME_ID:
                    self.u_mv = codec.valve_command_unpack(f.data).valve_voltage
                elif f.can_id == codec.CONTROLLER_STATUS_FRAME_ID:
                    self.node_state = codec.controller_status_unpack(f.data).node_state
                elif f.can_id == codec.CONTROLLER_TIMING_FRAME_ID:
                    self.timing_frames += 1


# ------------------------------------------------------------------ calibration and XCP
_CAL_METHODS = (
    "take_commit",
    "fault_flags",
    "active",
    "read",
    "write_working",
    "reset_working",
    "request_commit",
    "request_store",
    "store_requested",
    "take_store",
    "store_done",
    "store_failed",
    "status_image",
)


class Mismatch(AssertionError):
    """The C and the model answered differently."""


class TwinCalibration:
    """Calibration's API on a model Calibration and a CCalibration at once.

    Every call runs on both; results (or the exception raised) and afterwards
    both pages and the status block must be equal, else :class:`Mismatch`
    (also kept in :attr:`mismatches`, for calls from an adapter's thread).
    The model's result is returned.
    """

    def __init__(self, active: Params | None = None, *, fault_flags: int = 0) -> None:
        fc = need_c()
        self.py = Calibration(active, fault_flags=fault_flags)
        self.c = fc.CCalibration(active, fault_flags=fault_flags)
        self.mismatches: list[str] = []
        self.lock = threading.RLock()  # a call runs on both before another thread's may

    def fail(self, what: str) -> None:
        self.mismatches.append(what)
        raise Mismatch(what)

    def same_state(self, what: str) -> None:
        for page in (0, 1):
            if self.c.read(page, 0, len(pack_image(Params()))) != self.py.read(
                page, 0, len(pack_image(Params()))
            ):
                self.fail(f"{what}: page {page} differs")
        if self.c.status_image() != self.py.status_image():
            self.fail(f"{what}: status block differs")

    def __getattr__(self, name: str) -> Any:
        if name not in _CAL_METHODS:
            raise AttributeError(name)

        def both(*args: Any, **kwargs: Any) -> Any:
            with self.lock:
                return self._both(name, *args, **kwargs)

        return both

    def _both(self, name: str, *args: Any, **kwargs: Any) -> Any:
        outcome: list[tuple[Any, type | None]] = []
        raised: Exception | None = None
        for impl in (self.py, self.c):
            try:
                outcome.append((getattr(impl, name)(*args, **kwargs), None))
            except Exception as exc:  # compared below: both must raise alike
                outcome.append((None, type(exc)))
                raised = raised or exc
        if outcome[0] != outcome[1]:
            self.fail(f"{name}{args}: model {outcome[0]}, C {outcome[1]}")
        self.same_state(name)
        if raised is not None:
            raise raised
        return outcome[0][0]


class TwinSlave:
    """XcpSlave's API on the model's slave and the C's at once (over a TwinCalibration)."""

    def __init__(
        self,
        calibration: TwinCalibration,
        *,
        locked: bool = True,
        seed_state: int = 0x2545_F491,
        ticks: Callable[[], int] | None = None,
        daq: bool = True,
    ) -> None:
        from firmware_model.xcp_slave import XcpSlave

        fc = need_c()
        self.calibration = calibration
        self.py = XcpSlave(
            calibration.py, locked=locked, seed_state=seed_state, ticks=ticks, daq=daq
        )
        self.c = fc.CXcpSlave(
            calibration.c, locked=locked, seed_state=seed_state, ticks=ticks, daq=daq
        )

    @property
    def connected(self) -> bool:
        return self.py.connected

    @property
    def connects_refused(self) -> int:
        return self.py.connects_refused

    def handle(self, cto: bytes | bytearray) -> bytes | None:
        with self.calibration.lock:
            return self._handle(cto)

    def _handle(self, cto: bytes | bytearray) -> bytes | None:
        want = self.py.handle(cto)
        got = self.c.handle(cto)
        if (
            got != want
            or self.c.connected != self.py.connected
            or self.c.connects_refused != self.py.connects_refused
        ):
            self.calibration.fail(f"XCP {bytes(cto).hex()}: model {want!r}, C {got!r}")
        self.same_daq(f"XCP {bytes(cto).hex()}")
        self.calibration.same_state(f"XCP {bytes(cto).hex()}")
        return want

    @property
    def daq(self) -> Any:
        return self.py.daq

    def same_daq(self, what: str) -> None:
        py_used = self.py.daq.pool_used if self.py.daq is not None else 0
        if self.c.daq_pool_used != py_used:
            c_used = self.c.daq_pool_used
            self.calibration.fail(f"{what}: DAQ pool use, model {py_used}, C {c_used}")

    def daq_event(self, event: int, sample: Callable[[], bytes], timestamp: int) -> list[bytes]:
        """Both slaves' DTOs of an event over the same memory, compared."""
        with self.calibration.lock:
            want = self.py.daq_event(event, sample, timestamp)
            got = self.c.daq_event(event, sample, timestamp)
            if got != want:
                self.calibration.fail(f"DAQ event {event}: model {want!r}, C {got!r}")
            return want
