"""The C firmware is bit-exact with the Python model: primitives, laws, tables, NVM, codec, node.

Every test runs the same inputs through firmware_model and through the compiled
C (firmware_c.binding) and compares every output and every piece of state the two
expose.  Random inputs come from Hypothesis (modest example counts; the 10^6-step
run is benchmarks/firmware_c.py).  Without a C compiler these tests skip with the
reason; with one and no C built, they fail (tests/helpers/c_twin.py, need_c).
"""

from __future__ import annotations

import random
import zlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model import codec, e2e, nvm
from firmware_model.calibration import Calibration, touches_padding, validate
from firmware_model.controllers import (
    E_ABS_MAX_UM,
    Ilc58,
    It2Fuzzy,
    LearningIlc,
    Pid,
    TsObserver,
    cos2_q30,
    learning_dc_ok,
)
from firmware_model.fixedpoint import div_round, rshift_round, ssat
from firmware_model.params import CAL_SIZE, PARAMS, Params, pack_image, range_error
from tests.helpers.c_twin import (
    NodeTwin,
    RandomBench,
    need_c,
    random_params,
    random_valid_params,
    write_image,
)
from tests.helpers.hyp import heavy, light

pytestmark = [pytest.mark.c]

SLOW = heavy
I62 = st.integers(-(1 << 61), (1 << 61) - 1)
ERR = st.integers(-E_ABS_MAX_UM, E_ABS_MAX_UM)


@pytest.fixture(scope="module")
def fc():  # noqa: ANN201
    return need_c()


def _params(data: st.DataObject) -> Params:
    return random_params(random.Random(data.draw(st.integers(0, 2**32))))


# ------------------------------------------------------------------ primitives and tables
@given(x=I62, n=st.integers(1, 60), bits=st.integers(1, 63))
@light
def test_rounding_and_saturation_primitives_equal_the_model(fc, x: int, n: int, bits: int) -> None:
    lib = fc.require().lib
    assert lib.fw_host_rshift_round(x, n) == rshift_round(x, n)
    assert lib.fw_host_ssat(x, bits) == ssat(x, bits)


@given(a=I62, b=st.integers(-(1 << 40), 1 << 40).filter(bool))
@light
def test_div_round_is_half_away_from_zero_like_the_model(fc, a: int, b: int) -> None:
    assert fc.require().lib.fw_host_div_round(a, b) == div_round(a, b)


def test_rounding_ties_go_away_from_zero(fc) -> None:
    lib = fc.require().lib
    for a, want in [(15, 2), (-15, -2), (25, 3), (-25, -3), (14, 1), (-14, -1)]:
        assert lib.fw_host_div_round(a, 10) == div_round(a, 10) == want


@given(data=st.binary(min_size=1, max_size=8), data_id=st.integers(0, 0xFFFF))
@light
def test_crc8_equals_the_model(fc, data: bytes, data_id: int) -> None:
    assert fc.require().lib.fw_crc8(data_id, data, len(data)) == e2e.crc8(data_id, data)


def _rx_frame(counter: int, value: int, fault: int) -> bytes:
    """A SETPOINT-sized protected frame; fault 1: CRC broken, 2: short, 3: long."""
    data = bytearray(codec.SETPOINT_LENGTH)
    data[2] = value
    e2e.protect(codec.SETPOINT_FRAME_ID, data, counter & 0xF)
    if fault == 1:
        data[3] ^= 0x10
    return bytes(data[:5] if fault == 2 else data + b"\x00" if fault == 3 else data)


# periods of a sender one count per period, with the hostile input of issue 12: frames
# late or early (offset), repeated, under one counter with another payload (value),
# bursts of several per period, broken ones, and the node's timeouts (lost)
_rx_periods = st.lists(
    st.tuples(
        st.sampled_from([False] * 9 + [True]),  # the node's timeout expires before this period
        st.sampled_from([True] * 5 + [False]),  # a new period (False: a second tick in it)
        st.integers(0, 2),  # periods the sender skips (frames lost)
        st.lists(
            st.tuples(
                st.sampled_from([0, 0, 0, 0, -1, -2, 1, 2, -15, -16, 7]),  # counter offset
                st.integers(0, 2),  # payload variant
                st.sampled_from([0] * 12 + [1, 2, 3]),
            ),
            max_size=5,
        ),
    ),
    min_size=1,
    max_size=60,
)


@pytest.mark.slow
@given(_rx_periods)
@light
def test_e2e_receiver_decides_as_the_model(fc, periods) -> None:
    """The same periods through firmware_model's Receiver and the C's: the same frames accepted
    and refused, by reason, the same state; and never more accepted than the C keeps."""
    mod = fc.require()
    ffi, lib = mod.ffi, mod.lib
    py = e2e.Receiver(codec.SETPOINT_FRAME_ID, codec.SETPOINT_LENGTH)
    c = ffi.new("fw_e2e_rx_t *")
    lib.fw_e2e_rx_init(c, codec.SETPOINT_FRAME_ID, codec.SETPOINT_LENGTH)
    voided = ffi.new("uint8_t *")
    sent = 0
    for lost, new_period, skipped, frames in periods:
        if lost:
            py.lost()
            lib.fw_e2e_rx_lost(c)
        sent += 1 + skipped
        datas = [_rx_frame(sent + off, value, fault) for off, value, fault in frames]
        accepted, refused = py.period(datas, new_period)
        lib.fw_e2e_rx_begin(c, new_period)
        c_refused = []
        for data in datas:
            got = lib.fw_e2e_rx_frame(c, data, len(data), voided)
            c_refused += [e2e.REJ_COUNTER] * voided[0]
            if got != lib.FW_E2E_ACCEPTED:
                c_refused.append(got)
        lib.fw_e2e_rx_end(c)
        assert len(accepted) <= lib.FW_E2E_ACCEPT_MAX
        n = codec.SETPOINT_LENGTH
        c_accepted = [bytes(ffi.buffer(c.accepted[i], n)) for i in range(c.n_accepted)]
        assert c_accepted == accepted
        assert sorted(c_refused) == sorted(refused)
        assert (c.sync, c.ref, c.since) == (py.sync, py.ref, py.since)


@given(data=st.binary(max_size=300), start=st.integers(0, 0xFFFF_FFFF))
@light
def test_crc32_equals_zlib(fc, data: bytes, start: int) -> None:
    assert fc.require().lib.fw_crc32(data, len(data), start) == zlib.crc32(data, start)


@given(x=st.integers(-2 * E_ABS_MAX_UM << 16, 2 * E_ABS_MAX_UM << 16))
@light
def test_cos2_q30_equals_the_model(fc, x: int) -> None:
    assert fc.require().lib.fw_cos2_q30(x) == cos2_q30(x)


# ------------------------------------------------------------------ the parameter struct
@pytest.mark.slow
@given(data=st.data())
@light
def test_parameter_image_and_range_check_equal_the_table(fc, data: st.DataObject) -> None:
    from firmware_model.params import _CTYPES

    raw = {p.name: data.draw(st.integers(*_CTYPES[p.ctype][1:])) for p in PARAMS}
    values = Params(**raw)
    c = fc.c_params(values)
    assert fc.py_params(c) == values
    bad = fc.require().lib.fw_params_range_error(c)
    assert (PARAMS[bad].name if bad >= 0 else None) == range_error(values)


@given(
    m0=st.integers(-(2**31), 2**31 - 1) | st.integers(0, 20000 << 16),
    m1=st.integers(-(2**31), 2**31 - 1) | st.integers(-20000 << 16, 20000 << 16),
    u_max=st.integers(0, 12000),
)
@light
def test_commit_validation_equals_the_model(fc, m0: int, m1: int, u_max: int) -> None:
    values = Params(ilc_m0_q16=m0, ilc_m1_q16=m1, u_max_mv=u_max)
    assert fc.validate(values) == validate(values)


def test_validation_at_the_rules_edges(fc) -> None:
    edges = [0, 1, 60 << 16, (60 << 16) + 1, 10050 << 16, 20100 << 16, 20101 << 16, 20000 << 16]
    for m0 in edges:
        for m1 in [-m for m in edges] + edges:
            for u_max in (0, 1, 12000):
                values = Params(ilc_m0_q16=m0, ilc_m1_q16=m1, u_max_mv=u_max)
                assert fc.validate(values) == validate(values), (m0, m1, u_max)


# ------------------------------------------------------------------ the laws
def _ilc_state(s) -> tuple:  # noqa: ANN001
    return (s.u_uv, s.e_prev_um)


def _pid_state(s) -> tuple:  # noqa: ANN001
    return (s.i_q32, s.d_uv, s.e_prev_um, bool(s.primed), s.p_uv, s.i_uv)


def _transfer(t) -> tuple:  # noqa: ANN001
    return (t.bump_q8, t.pending_uv, bool(t.armed))


def _it2_state(s) -> tuple:  # noqa: ANN001
    return (s.e_prev_um, _transfer(s.transfer))


def _tso_state(s) -> tuple:  # noqa: ANN001
    return (s.ehat_q16, s.u_prev_uv, bool(s.primed), _transfer(s.transfer))


LAWS = {
    "ilc58": (Ilc58, "fw_ilc58", "fw_ilc58_t", _ilc_state),
    "pid": (Pid, "fw_pid", "fw_pid_t", _pid_state),
    "it2_fuzzy": (It2Fuzzy, "fw_it2", "fw_it2_t", _it2_state),
    "ts_observer": (TsObserver, "fw_tso", "fw_tso_t", _tso_state),
}


@pytest.mark.parametrize("law", sorted(LAWS))
@given(data=st.data())
@heavy
def test_each_law_step_for_step(fc, law: str, data: st.DataObject) -> None:
    py_cls, prefix, ctype, state = LAWS[law]
    mod = fc.require()
    lib, ffi = mod.lib, mod.ffi
    params = _params(data)
    py = py_cls(params)
    c = ffi.new(f"{ctype} *")
    getattr(lib, f"{prefix}_init")(c, fc.c_params(params))
    getattr(lib, f"{prefix}_reset")(c)
    rng = random.Random(data.draw(st.integers(0, 2**32)))
    e = 0
    for k in range(200):
        r = rng.random()
        if r < 0.03:
            py.reset()
            getattr(lib, f"{prefix}_reset")(c)
        elif r < 0.06:
            u, ep = rng.randint(-12_000_000, 12_000_000), rng.randint(-E_ABS_MAX_UM, E_ABS_MAX_UM)
            py.track(u, ep)
            getattr(lib, f"{prefix}_track")(c, u, ep)
        elif r < 0.08:
            p2 = random_params(rng)
            py.init(p2)
            getattr(lib, f"{prefix}_init")(c, fc.c_params(p2))
        e = rng.randint(-E_ABS_MAX_UM, E_ABS_MAX_UM) if r > 0.9 else e + rng.randint(-500, 500)
        e = max(-E_ABS_MAX_UM, min(E_ABS_MAX_UM, e))
        assert getattr(lib, f"{prefix}_step")(c, e) == py.step(e), (law, k)
        assert state(c) == _py_state(law, py), (law, k)


def _py_state(law: str, py) -> tuple:  # noqa: ANN001
    if law == "ilc58":
        return (py.u_uv, py.e_prev_um)
    if law == "pid":
        return (py.i_q32, py.d_uv, py.e_prev_um, py.primed, py.p_uv, py.i_uv)
    t = py.transfer
    transfer = (t.bump_q8, t.pending_uv, t.armed)
    if law == "it2_fuzzy":
        return (py.e_prev_um, transfer)
    return (py.ehat_q16, py.u_prev_uv, py.primed, transfer)


@given(data=st.data())
@heavy
def test_learning_ilc_outputs_and_stored_trial_step_for_step(fc, data: st.DataObject) -> None:
    mod = fc.require()
    lib, ffi = mod.lib, mod.ffi
    params = _params(data)
    py = LearningIlc(params)
    c = ffi.new("fw_lilc_t *")
    lib.fw_lilc_setup(c, fc.c_params(params))
    rng = random.Random(data.draw(st.integers(0, 2**32)))
    n = py.n
    e = 0
    for k in range(6 * n + 20):
        r = rng.random()
        if r < 0.01:
            py.reset()
            lib.fw_lilc_reset(c)
        elif r < 0.02:
            py.note_missing()
            lib.fw_lilc_note_missing(c)
            continue
        elif r < 0.03:
            py.invalidate_trial()
            lib.fw_lilc_invalidate_trial(c)
        elif r < 0.035:
            p2 = random_params(rng) if rng.random() < 0.5 else params
            py.init(p2)
            lib.fw_lilc_init(c, fc.c_params(p2))
            n = py.n
        e = max(-E_ABS_MAX_UM, min(E_ABS_MAX_UM, e + rng.randint(-3000, 3000)))
        start = k % max(n, 1) == 0 and rng.random() > 0.05
        assert lib.fw_lilc_step(c, e, start) == py.step(e, int(start)), k
        if rng.random() < 0.5:
            py.run_due_update()
            lib.fw_lilc_run_due_update(c)
        assert (c.trials, c.updates, c.frozen, c.idx, c.n) == (
            py.trials,
            py.updates,
            py.frozen,
            py.idx,
            py.n,
        )
        assert bytes(ffi.buffer(c.uff)) == py.uff.tobytes(), k
        assert bytes(ffi.buffer(c.ebuf)) == py.ebuf.tobytes(), k


@given(data=st.data())
@light
def test_learning_dc_condition_equals_the_model(fc, data: st.DataObject) -> None:
    params = _params(data)
    assert bool(fc.require().lib.fw_learning_dc_ok(fc.c_params(params))) == learning_dc_ok(params)


# ------------------------------------------------------------------ NVM
@given(data=st.data())
@heavy
def test_nvm_image_and_decode_equal_the_model(fc, data: st.DataObject) -> None:
    params = random_valid_params(random.Random(data.draw(st.integers(0, 2**32))))
    image = nvm.encode(params)
    assert fc.nvm_encode(params) == image
    flipped = bytearray(image)
    if data.draw(st.booleans()):
        flipped[data.draw(st.integers(0, len(image) - 1))] ^= 1 << data.draw(st.integers(0, 7))
    for blob in (bytes(flipped), image[: data.draw(st.integers(0, len(image)))], None):
        assert fc.nvm_decode(blob) == nvm.decode(blob)


@given(blob=st.binary(max_size=200))
@light
def test_nvm_decode_of_arbitrary_bytes_equals_the_model(fc, blob: bytes) -> None:
    assert fc.nvm_decode(blob) == nvm.decode(blob)


def test_nvm_image_of_an_invalid_set_is_refused_alike(fc) -> None:
    bad = Params(ilc_m0_q16=0)
    body = bytearray(nvm.encode(Params()))
    body[nvm.HEADER_SIZE : nvm.HEADER_SIZE + CAL_SIZE] = pack_image(bad)
    body[-4:] = nvm.crc32(body[:-4]).to_bytes(4, "little")
    assert fc.nvm_decode(bytes(body)) == nvm.decode(bytes(body))
    assert "invalid set" in fc.nvm_decode(bytes(body)).reason


# ------------------------------------------------------------------ the generated codec
@given(data=st.data())
@light
def test_generated_codec_equals_the_firmware_codec(fc, data: st.DataObject) -> None:
    mod = fc.require()
    lib, ffi = mod.lib, mod.ffi
    raw8 = data.draw(st.binary(min_size=8, max_size=8))
    fb = ffi.new("struct pneubench_plant_feedback_t *")
    lib.pneubench_plant_feedback_unpack(fb, raw8, 8)
    m = codec.plant_feedback_unpack(raw8)
    assert (fb.crc, fb.alive_counter, fb.valve_timeout, fb.hard_stop_contact) == m[:4]
    assert (fb.rod_position, fb.pressure_a, fb.pressure_b, fb.experiment_mismatch) == m[4:]
    sp = ffi.new("struct pneubench_setpoint_t *")
    lib.pneubench_setpoint_unpack(sp, raw8, 8)
    s = codec.setpoint_unpack(raw8)
    assert (sp.crc, sp.alive_counter, sp.enable, sp.trial_start) == s[:4]
    assert (sp.controller_select, sp.position_setpoint) == s[4:]
    ex = ffi.new("struct pneubench_excitation_t *")
    lib.pneubench_excitation_unpack(ex, raw8[:4], 4)
    assert (ex.crc, ex.alive_counter, ex.excitation_voltage) == codec.excitation_unpack(raw8[:4])
    u8 = st.integers(0, 255)
    vc = codec.ValveCommand(
        data.draw(u8), data.draw(st.integers(0, 15)), data.draw(st.integers(-32768, 32767)), 1
    )
    out = ffi.new("uint8_t[8]")
    cvc = ffi.new("struct pneubench_valve_command_t *", vc._asdict())
    assert lib.pneubench_valve_command_pack(out, cvc, 8) == 4
    assert bytes(out[0:4]) == codec.valve_command_pack(vc)
    stt = codec.ControllerStatus(
        *[data.draw(u8) for _ in range(2)],
        data.draw(st.integers(0, 15)),
        data.draw(st.integers(0, 15)),
        data.draw(u8),
        data.draw(st.integers(-32768, 32767)),
        data.draw(u8),
        data.draw(st.integers(0, 63)),
        data.draw(st.integers(0, 63)),
    )
    cst = ffi.new("struct pneubench_controller_status_t *", stt._asdict())
    assert lib.pneubench_controller_status_pack(out, cst, 8) == 8
    assert bytes(out[0:8]) == codec.controller_status_pack(stt)


# ------------------------------------------------------------------ the node
@pytest.mark.slow
@given(seed=st.integers(0, 2**32), fault=st.sampled_from([0.0, 0.02, 0.1, 0.3]))
@SLOW
def test_node_on_random_traffic_with_faults_and_commits(fc, seed: int, fault: float) -> None:
    rng = random.Random(seed)
    twin = NodeTwin(random_valid_params(rng))
    RandomBench(rng, fault_rate=fault).run(twin, 300)


@pytest.mark.parametrize("trigger_frame", [False, True])
def test_node_with_task_timing_sends_the_same_timing_frames(fc, trigger_frame: bool) -> None:
    rng = random.Random(7)
    twin = NodeTwin(Params(), timing=trigger_frame)
    bench = RandomBench(rng, fault_rate=0.02)
    bench.run(twin, 450)
    assert twin.py.ticks == 450 + bench.same_period_ticks


def test_node_refuses_an_initial_set_outside_the_limits_alike(fc) -> None:
    from firmware_model.hal import MemoryDriver
    from firmware_model.node import FirmwareNode

    bad = Params(u_max_mv=13000)
    with pytest.raises(ValueError) as py_exc:
        FirmwareNode(MemoryDriver(), bad)
    with pytest.raises(ValueError) as c_exc:
        fc.CFirmwareNode(MemoryDriver(), bad)
    assert str(c_exc.value) == str(py_exc.value)


def test_a_set_outside_the_limits_applied_latches_fault_alike(fc) -> None:
    twin = NodeTwin()
    bench = RandomBench(random.Random(3), fault_rate=0.0)
    bench.run(twin, 20)
    twin.py.apply_params(Params(u_max_mv=13000))
    twin.c.apply_params(Params(u_max_mv=13000))
    bench.run(twin, 5)
    assert twin.py.state == 4  # FAULT


# ------------------------------------------------------------------ calibration pages
@given(seed=st.integers(0, 2**32))
@heavy
def test_calibration_pages_commits_and_stores_equal_the_model(fc, seed: int) -> None:
    rng = random.Random(seed)
    start = random_valid_params(rng)
    py, c = Calibration(start, fault_flags=rng.choice([0, 4])), fc.CCalibration(start)
    if py.fault_flags():
        c = fc.CCalibration(start, fault_flags=4)
    for _ in range(60):
        r = rng.random()
        if r < 0.4:
            offset = rng.randrange(CAL_SIZE)
            blob = bytes(rng.randrange(256) for _ in range(rng.randint(1, 6)))
            taken = []
            for cal in (py, c):
                try:
                    cal.write_working(offset, blob)
                    taken.append(True)
                except IndexError:
                    taken.append(False)
            inside = offset + len(blob) <= CAL_SIZE
            assert taken == [inside and not touches_padding(offset, len(blob))] * 2
        elif r < 0.55:
            assert c.request_commit() == py.request_commit()
        elif r < 0.65:
            assert c.take_commit() == py.take_commit()
        elif r < 0.7:
            img = bytes(pack_image(random_params(rng)))
            write_image(py, img)
            write_image(c, img)
        elif r < 0.75:
            py.reset_working()
            c.reset_working()
        elif r < 0.8:
            py.request_store()
            c.request_store()
        elif r < 0.85:
            assert c.take_store() == py.take_store()
            if rng.random() < 0.5:
                py.store_done()
                c.store_done()
            else:
                py.store_failed(3)
                c.store_failed(3)
        for page in (0, 1):
            assert c.read(page, 0, CAL_SIZE) == py.read(page, 0, CAL_SIZE)
        assert c.status_image() == py.status_image()
        assert c.fault_flags() == py.fault_flags()
        assert c.store_requested() == py.store_requested()
        assert c.active() == py.active()
