"""Fuzz targets: random input to every decoder and loader, which may answer only as documented.

Each target takes one random input and returns normally when the code under
test answered as its contract says (a counted rejection in a node, an error
of the documented kind with one line of text from a loader), and raises
:class:`Finding` otherwise (any other exception, a multi-line message, a
response that breaks the protocol).  :func:`strategies` gives the Hypothesis
strategy of each; tests/hostile/test_fuzz.py runs a few hundred cases per target,
``benchmarks/fuzz.py`` 10^5 or more and reports the rate and the findings.

Targets: ``firmware`` (frames into the firmware node, tick by tick),
``plant`` (frames into the plant's bridge node), ``decoders`` (every frame
codec of both the protocol layer and the firmware on any bytes), ``xcp``
(command packets into the XCP slave), ``scenario`` (TOML text) and
``scenario_data`` (parsed values), ``gains_file`` (a saved set's bytes),
``trace`` (a trace file's bytes, each format, then the report's metrics).
"""

from __future__ import annotations

import random
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

import dbc
from dbc import e2e
from dbc.codec import codec
from dbc.experiment import ExperimentListener
from firmware_model import codec as fw_codec
from firmware_model.calibration import Calibration
from firmware_model.hal import CanFrame, MemoryDriver
from firmware_model.node import FirmwareNode
from firmware_model.xcp_slave import MAX_CTO, XcpSlave
from host.analysis import results
from host.analysis.trace import TraceError, open_writer, read
from host.gains import files as gains_files
from host.interfaces.faultspec import MALFORMED_KINDS
from host.scenarios import scenario as scenario_file
from host.scenarios.scenario import _TOP_KEYS, ScenarioError, parse
from sim_bridge.node import BridgeNode
from sim_bridge.params import PlantParams
from sim_bridge.plant import Plant

if TYPE_CHECKING:  # hypothesis is a test dependency, imported in strategies()
    from hypothesis.strategies import SearchStrategy

OUR_IDS = (*dbc.CONTROL_FRAME_IDS, dbc.CONTROLLER_TIMING_ID, dbc.XCP_MASTER_ID, dbc.XCP_SLAVE_ID)
TRACE_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc")


class Finding(AssertionError):
    """An input the code under test did not answer as documented."""


def _one_line(exc: BaseException, allowed: tuple[type[BaseException], ...], what: str) -> None:
    if not isinstance(exc, allowed):
        raise Finding(f"{what}: {type(exc).__name__}: {exc}") from exc
    text = str(exc)
    if not text or "\n" in text:
        raise Finding(f"{what}: not one line: {text!r}") from exc


# -- nodes and decoders ---------------------------------------------------------------------
def firmware(periods: list[list[tuple[int, bytes]]]) -> None:
    """Frames into the firmware node, one list per tick: it ticks, counts, never raises."""
    drv = MemoryDriver()
    node = FirmwareNode(drv)
    for frames in periods:
        drv.rx.extend(CanFrame(i, d) for i, d in frames)
        node.tick()
    if node.state not in range(5) or not -12000 <= node.u_mv <= 12000:
        raise Finding(f"firmware: state {node.state}, command {node.u_mv} mV")


class _Bus(can.BusABC):
    """A bus that holds what a test queues (the plant node reads it) and drops what is sent."""

    def __init__(self) -> None:
        self.rx: list[can.Message] = []
        super().__init__(channel="fuzz")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.rx.pop(0) if self.rx else None), False


def plant(periods: list[list[can.Message]]) -> None:
    """Frames into the plant's bridge node, one list per tick: it counts, never raises."""

    bus = _Bus()
    node = BridgeNode(bus, Plant(PlantParams(orientation="horizontal")))
    for k, frames in enumerate(periods):
        bus.rx.extend(frames)
        node.tick(k * dbc.PERIOD_S)
    if not -12.0 <= node.voltage_v <= 12.0:
        raise Finding(f"plant: held {node.voltage_v} V")
    bus.shutdown()


def decoders(frame: tuple[int, bytes]) -> None:
    """Every codec on any bytes: the protocol layer's decode, the firmware's unpack."""
    frame_id, data = frame
    if frame_id == dbc.EXPERIMENT_INFO_ID:  # multiplexed: the nodes' own decoder
        ExperimentListener(keep=1).take(frame_id, data)
        return
    c = codec(frame_id)
    c.decode(data)
    c.decode_raw(data)
    unpack = {
        dbc.PLANT_FEEDBACK_ID: fw_codec.plant_feedback_unpack,
        dbc.VALVE_COMMAND_ID: fw_codec.valve_command_unpack,
        dbc.SETPOINT_ID: fw_codec.setpoint_unpack,
        dbc.CONTROLLER_STATUS_ID: fw_codec.controller_status_unpack,
        dbc.CONTROLLER_TIMING_ID: fw_codec.controller_timing_unpack,
    }.get(frame_id)
    if unpack is not None and len(data) == c.length:
        unpack(data)  # the node checks the length first; on that length it must not raise


def xcp(packets: list[bytes]) -> None:
    """Command packets into an unlocked slave: each answer None or at most MAX_CTO bytes."""
    slave = XcpSlave(Calibration(), locked=False)
    for cto in packets:
        res = slave.handle(cto)
        if res is not None and not (1 <= len(res) <= MAX_CTO and res[0] in (0xFF, 0xFE)):
            raise Finding(f"xcp: {cto.hex()} -> {res.hex()}")
    slave.calibration.take_commit()


# -- loaders ---------------------------------------------------------------------------------
def scenario(text: bytes) -> None:
    try:
        scenario_file.loads(text, source="fuzz.toml")
    except Exception as exc:
        _one_line(exc, (ScenarioError,), "scenario")


def scenario_data(data: dict[str, object]) -> None:
    try:
        parse(data, source="fuzz")
    except Exception as exc:
        _one_line(exc, (ScenarioError,), "scenario_data")


def gains_file(data: bytes) -> None:
    try:
        gains_files.loads(data, source="fuzz.json")
    except Exception as exc:
        _one_line(exc, (ValueError,), "gains_file")


def trace(case: tuple[str, bytes]) -> None:
    """A trace file's bytes: read (TraceError or frames), then the report's metrics."""

    suffix, data = case
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"fuzz{suffix}"
        path.write_bytes(data)
        try:
            records = read(path)
        except Exception as exc:
            _one_line(exc, (TraceError,), f"trace {suffix}")
            return
    if not records:
        return
    try:
        results.assemble(None, records, clock=None, processes=False, wall_s=None, nodes=None)
    except Exception as exc:
        _one_line(exc, (ValueError,), f"report {suffix}")


TARGETS: dict[str, Callable[[Any], None]] = {
    "firmware": firmware,
    "plant": plant,
    "decoders": decoders,
    "xcp": xcp,
    "scenario": scenario,
    "scenario_data": scenario_data,
    "gains_file": gains_file,
    "trace": trace,
}


def strategies() -> dict[str, SearchStrategy[object]]:
    """The Hypothesis strategy of each target (imported here: a test dependency)."""
    from hypothesis import strategies as st

    ids = st.sampled_from(OUR_IDS) | st.integers(0, 0x7FF)
    payload = st.binary(max_size=9)
    return {
        **_frame_strategies(st, ids, payload),
        "decoders": st.tuples(
            st.sampled_from(sorted(m.frame_id for m in dbc.load().messages)), st.binary(max_size=12)
        ),
        "xcp": st.lists(
            st.one_of(
                st.binary(max_size=8),
                st.tuples(st.sampled_from(range(0xE0, 0x100)), st.binary(max_size=7)).map(
                    lambda t: bytes([t[0]]) + t[1]
                ),
            ),
            max_size=30,
        ),
        **_file_strategies(st),
    }


def _protected(st: Any, frame_id: int) -> Any:
    """Frames that pass the CRC now and then: random signals, a good E2E trailer."""
    n = codec(frame_id).length if frame_id in dbc.CONTROL_FRAME_IDS else 8

    def build(body: bytes, counter: int) -> bytes:
        data = bytearray(body.ljust(n, b"\0")[:n])
        if n >= 2:
            e2e.protect(dbc.e2e_data_id(frame_id), data, counter)
        return bytes(data)

    return st.builds(build, st.binary(min_size=n, max_size=n), st.integers(0, 15))


def _message(frame: tuple[int, bytes], kind: str | None) -> can.Message:
    """A python-can message of ``frame``, malformed as ``kind`` says (None: well-formed)."""
    frame_id, data = frame
    flags: dict[str, Any] = {"is_extended_id": kind == "extended", "is_fd": kind == "fd"}
    if kind == "remote":
        return can.Message(
            arbitration_id=frame_id,
            is_remote_frame=True,
            dlc=len(data) % 9,
            is_extended_id=False,
        )
    if kind == "error":
        flags["is_error_frame"] = True
    return can.Message(arbitration_id=frame_id, data=data, **flags)


def _frame_strategies(st: Any, ids: Any, payload: Any) -> dict[str, Any]:
    """Batches of frames for the firmware (id, data) and for the plant (python-can messages)."""
    fw_frame = st.one_of(
        st.tuples(ids, payload),
        st.sampled_from((dbc.PLANT_FEEDBACK_ID, dbc.SETPOINT_ID)).flatmap(
            lambda i: st.tuples(st.just(i), _protected(st, i))
        ),
    )
    plant_frame = st.builds(
        _message,
        st.one_of(
            st.tuples(ids, payload),
            st.tuples(st.just(dbc.VALVE_COMMAND_ID), _protected(st, dbc.VALVE_COMMAND_ID)),
        ),
        st.none() | st.sampled_from(MALFORMED_KINDS[1:]),
    )
    return {
        "firmware": st.lists(st.lists(fw_frame, max_size=5), max_size=12),
        "plant": st.lists(st.lists(plant_frame, max_size=4), max_size=6),
    }


def _file_strategies(st: Any) -> dict[str, Any]:
    """Files a user hands over: scenario bytes and tables, gains files, traces."""
    toml_atoms = st.sampled_from(
        [
            'name = "x"\n',
            "duration_s = 1e12\n",
            "repeat = 10000\n",
            "[[reference]]\nhold = 0.1\nfor_s = 0.5\n",
            "[[reference]]\nramp_to = 0.15\nfor_s = 1e7\n",
            "[[reference]]\nsine = { offset = 0.1, amplitude = 0.05, freq_hz = 1 }\nfor_s = 1\n",
            'controller = ["ilc"]\n',
            "trial_s = 0.001\n",
            "[plant]\nhard_stop_stiffness_n_m = 1e300\n",
            "[gains]\nilc_m0 = 1e40\n",
            "[[gain_change]]\nt = 1\ngains = { pid_kp = -1 }\n",
            '[[fault]]\nname = "drop"\np = 2\n',
            "payload = [[0.0, 10.0], [0.0, 5.0]]\n",
            "x = " + "[" * 300 + "]" * 300 + "\n",
            "seed = 1.5\n",
        ]
    )
    json_like = st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda inner: (
            st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
        ),
        max_leaves=20,
    )
    top = st.dictionaries(st.sampled_from(sorted(_TOP_KEYS)), json_like, max_size=6)
    return {
        "scenario": st.one_of(
            st.binary(max_size=400),
            st.lists(toml_atoms, max_size=6).map(lambda parts: "".join(parts).encode()),
        ),
        "scenario_data": top.map(
            lambda d: {"name": "x", "reference": [{"hold": 0.1, "for_s": 1}], **d}
        ),
        "gains_file": st.one_of(
            st.binary(max_size=300),
            st.builds(
                lambda params: (
                    '{"format": "pneubench-gains", "version": 1, "params": ' + params + "}"
                ).encode(),
                st.sampled_from(
                    [
                        "{}",
                        '{"u_max_mv": {"raw": 99999999999}}',
                        "[]",
                        '{"pid_kp_q16": {"raw": true}}',
                        '{"nope": {"raw": 1}}',
                    ]
                ),
            ),
        ),
        "trace": st.tuples(st.sampled_from(TRACE_SUFFIXES), st.binary(max_size=600)),
    }


def mutate(data: bytes, rng: random.Random, n: int = 4) -> bytes:
    """``data`` with up to ``n`` random byte edits (for seeding from valid files)."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, n)):
        op = rng.random()
        if op < 0.4 and buf:
            buf[rng.randrange(len(buf))] = rng.randrange(256)
        elif op < 0.7:
            buf.insert(rng.randrange(len(buf) + 1), rng.randrange(256))
        elif buf:
            del buf[rng.randrange(len(buf))]
    return bytes(buf)


def valid_traces(records: Iterable[can.Message], tmp: Path) -> dict[str, bytes]:
    """The bytes of one small trace in every format (seeds for the trace target)."""

    out = {}
    msgs = list(records)
    for suffix in TRACE_SUFFIXES:
        path = tmp / f"seed{suffix}"
        writer = open_writer(path)
        for m in msgs:
            writer.on_message_received(m)
        writer.stop()
        out[suffix] = path.read_bytes()
    return out
