"""The lock-step tick as one compiled loop: host, plant, C firmware and recorder, no bus objects.

:func:`run_ticks` runs ticks ``k0 .. k1-1`` of a run in the order of
:func:`host.bench.lockstep.run`, frame for frame::

    host      SETPOINT (the re-arm rule), EXPERIMENT, EXPERIMENT_INFO once a
              second, EXCITATION (identify); recorded as its own frames
    (XCP)     the frames of a gain push staged before this tick, or confirmed
              after the last one (the runner's, :mod:`host.bench.kernel`), as
              the nodes and the recorder see them
    plant     the period's VALVE_COMMAND through the bridge's E2E receiver,
              range check, valve watchdog; the plant held over the period that
              ended; the sensor; PLANT_FEEDBACK
    firmware  the period's frames, in bus order, into the C firmware's tick
              (``fw_host_tick``); VALVE_COMMAND and CONTROLLER_STATUS out
    host      CONTROLLER_STATUS's NodeState for the next SETPOINT

Every frame goes into preallocated arrays (id, tick, length, 8 data bytes,
own or received) in the order the bench's recorder writes them, so the
runner's records, trace and metrics are the bench's.

One source: this module is glue.  What it computes is done by the functions
the Python nodes call, compiled by numba from their own source: the plant's
physics (:mod:`sim_bridge.compiled`, :func:`~sim_bridge.compiled.advance_tuples`)
and its period bookkeeping (:mod:`sim_bridge.plant`), the sensor
(:mod:`sim_bridge.sensor`), the bridge's clamp and valve watchdog
(:mod:`sim_bridge.node`), the host's re-arm rule (:mod:`host.nodes.sender`),
the E2E protection through the library's CRC table (:mod:`dbc.e2e`); the
frame layouts are packers generated from the DBC (:meth:`dbc.codec.FrameCodec.
array_packer_source`); the firmware is the C firmware itself, and the
bridge's E2E receiver is the C firmware's receiver (``fw_e2e_rx_*``, the
twin of :class:`dbc.e2e.Receiver` that tests/firmware_c/test_firmware_c.py holds equal).

The twin: the order of the tick above (lockstep.run's loop, BridgeNode.tick's
flow around the functions it calls, HostSender.send's frames, the recorder's
order and directions) is written here a second time, in the ~150 lines
below.  tests/golden/test_golden.py holds it equal: the kernel's traces are the bus
path's, byte for byte, for every shipped scenario and for drawn gains,
payloads, plant parameters and references.

The names below without a value (``pack_setpoint``..., ``fw_host_tick``...) are
bound when :mod:`host.bench.kernel_build` compiles the loop: the generated
codec, the DBC's constants and the C firmware's entry points.  State crosses
between segments in two arrays, ``ist`` (integers) and ``fst`` (floats),
indexed by the ``I_*`` and ``F_*`` constants.
"""

# ruff: noqa: F821  (the names bound at compile time, declared below by annotation)

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from dbc.e2e import crc_in, protect_in
from host.nodes.sender import rearm_step
from sim_bridge.compiled import advance_tuples
from sim_bridge.node import clamp, valve_watchdog
from sim_bridge.plant import period_constants, period_start, same_hold
from sim_bridge.sensor import delayed, quantised

if TYPE_CHECKING:  # the loop's arrays (numba compiles it; annotations are not read)
    import numpy as np

# ---------------------------------------------------------------------- bound by kernel_build
pack_setpoint: Callable[..., None]
pack_experiment: Callable[..., None]
pack_feedback: Callable[..., None]
unpack_payload: Callable[..., tuple]
unpack_volts: Callable[..., tuple]
unpack_state: Callable[..., tuple]
fw_host_tick: Callable[..., int]
fw_e2e_rx_begin: Callable[..., None]
fw_e2e_rx_frame: Callable[..., int]
fw_e2e_rx_end: Callable[..., None]
fw_e2e_rx_lost: Callable[..., None]
voidptr: Callable[[int], Any]
SETPOINT_ID: int
EXPERIMENT_ID: int
EXPERIMENT_INFO_ID: int
EXCITATION_ID: int
PLANT_FEEDBACK_ID: int
VALVE_COMMAND_ID: int
CONTROLLER_STATUS_ID: int
SP_LEN: int
EXP_LEN: int
INFO_LEN: int
EXC_LEN: int
FB_LEN: int
VC_LEN: int
ST_LEN: int
SP_CRC: int
EXP_CRC: int
INFO_CRC: int
EXC_CRC: int
FB_CRC: int
ST_CRC: int
VOLTS_LO: float
VOLTS_HI: float
POS_LIMITS: tuple[float, float]
PA_LIMITS: tuple[float, float]
PB_LIMITS: tuple[float, float]
STATE_SAFE: int
INFO_EVERY: int
PERIOD: float
REC: int
"""Bytes of one frame record of the C host driver (id u16, length, 8 data bytes)."""
RX_ACCEPTED: int
RX_N_ACCEPTED: int
HOST_TX: int
"""Offsets into the C bridge receiver (its accepted payloads, their count) and the C host
driver (its transmit records)."""

# ---------------------------------------------------------------------- the state arrays
I_STOP, I_KEY_STOP, I_STARTED, I_WITHOUT, I_TIMED_OUT, I_USED, I_TIMEOUTS = range(7)
I_REJ_LENGTH, I_REJ_CRC, I_REJ_COUNTER, I_REJ_RANGE = range(7, 11)
I_FB_COUNTER, I_SP_COUNTER, I_EXP_COUNTER, I_INFO_COUNTER, I_EXC_COUNTER = range(11, 16)
I_SP_SENT, I_REARMING, I_SINCE_PULSE, I_REARMS, I_RETRIES, I_FW_STATE = range(16, 22)
I_CONTACT, I_N_CMD, I_FRAMES, I_READS, I_PERIODS, I_LATE = range(22, 28)
N_INT = 28
F_Y = 0
"""y: 9 floats from here (x, v, p_A, p_B, T_A, T_B, spool, valve masses)."""
F_K1 = 9
"""f(y) of the last period's end: 9 floats from here."""
F_H, F_KEY_V, F_KEY_P, F_PAYLOAD, F_VOLTAGE, F_REPORTED, F_ANNOUNCED, F_T_FAILED = range(18, 26)
N_FLOAT = 26
OK, COLLAPSED, FULL = 0, 1, 2
"""What :func:`run_ticks` returns with the tick it reached: done, the plant's step size
collapsed in that tick, the frame arrays full."""


def _record(
    fid: Any, ftick: Any, flen: Any, fown: Any, ist: Any, frame_id: int, k: int, n: int, own: int
) -> int:
    """A new frame record (its bytes are written by the caller); its index."""
    i = ist[I_FRAMES]
    fid[i] = frame_id
    ftick[i] = k
    flen[i] = n
    fown[i] = own
    ist[I_FRAMES] = i + 1
    return int(i)


def _to_firmware(rxb: Any, count: int, frame_id: int, data: Any, n: int) -> int:
    """One frame into the C firmware's receive records; the new count."""
    at = count * REC
    rxb[at] = frame_id & 0xFF
    rxb[at + 1] = frame_id >> 8
    rxb[at + 2] = n
    for j in range(8):
        rxb[at + 3 + j] = data[j] if j < n else 0
    return count + 1


def _bridge_commands(
    ist: Any, cmd: Any, cmd_len: Any, rx: int, rxv: Any, voided: Any
) -> tuple[bool, float]:
    """The period's VALVE_COMMAND frames through the bridge's E2E receiver and range check.

    BridgeNode._take_frames: whether a usable command was among them, and the
    newest one's voltage (V); refusals counted by reason.
    """
    fw_e2e_rx_begin(voidptr(rx), 1)
    for i in range(ist[I_N_CMD]):
        got = fw_e2e_rx_frame(voidptr(rx), voidptr(cmd[i].ctypes.data), cmd_len[i],
                              voidptr(voided.ctypes.data))  # fmt: skip
        ist[I_REJ_COUNTER] += voided[0]
        if got == 0:
            ist[I_REJ_LENGTH] += 1
        elif got == 1:
            ist[I_REJ_CRC] += 1
        elif got == 2:
            ist[I_REJ_COUNTER] += 1
    fw_e2e_rx_end(voidptr(rx))
    ist[I_N_CMD] = 0
    found = False
    newest = 0.0
    for i in range(rxv[RX_N_ACCEPTED]):
        (volts,) = unpack_volts(rxv, RX_ACCEPTED + 8 * i)
        if volts < VOLTS_LO or volts > VOLTS_HI:
            ist[I_REJ_RANGE] += 1
            continue
        newest = volts
        ist[I_USED] += 1
        found = True
    return found, newest


def _plant_step(ist: Any, fst: Any, volts: float, payload: float, plant: tuple) -> bool:
    """Plant.step: hold ``volts`` over a period with ``payload``; False if it collapsed."""
    pair, vmax, smax, pmass, gravity, vertical, lags, c, atol, rtol, clamp_m = plant
    s_target, inv_m, fg = period_constants(volts, payload, vmax, smax, pmass, gravity, vertical)
    y0 = [fst[F_Y + j] for j in range(9)]
    y, stop = period_start(y0, ist[I_STOP], s_target, lags, payload != fst[F_PAYLOAD])
    key = (fst[F_KEY_V], fst[F_KEY_P], ist[I_KEY_STOP])
    fresh = not same_hold(key, volts, payload, stop)
    ys = (y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8])
    k = F_K1
    dydt = (fst[k], fst[k + 1], fst[k + 2], fst[k + 3], fst[k + 4], fst[k + 5], fst[k + 6],
            fst[k + 7], fst[k + 8])  # fmt: skip
    run = advance_tuples(pair, ys, dydt, fresh, fst[F_H], PERIOD, stop, s_target, inv_m, fg, c,
                         atol, rtol, clamp_m)  # fmt: skip
    ist[I_STOP] = stop
    if run.collapsed:
        fst[F_T_FAILED] = run.t_s
        return False
    for j in range(9):
        fst[F_Y + j] = run.y[j]
        fst[F_K1 + j] = run.dydt[j]
    fst[F_H] = run.h
    ist[I_STOP] = run.stop
    fst[F_KEY_V] = volts
    fst[F_KEY_P] = payload
    ist[I_KEY_STOP] = run.stop
    fst[F_PAYLOAD] = payload
    ist[I_CONTACT] = 1 if run.contact else 0
    ist[I_PERIODS] += 1
    return True


def _read_sensor(ist: Any, x: float, sensor: tuple, noise: Any, line: Any) -> float:
    """PositionSensor.read: delay, noise, quantisation."""
    delay, noise_on, quantum = sensor
    if delay:
        x = delayed(line, ist[I_READS], x, delay)
    if noise_on:
        x += noise[ist[I_READS]]
    ist[I_READS] += 1
    if quantum:
        x = quantised(x, quantum)
    return x


# Kept whole (over 80 lines): the kernel engine's hot loop, compiled by numba.njit
# (kernel_build.LOOP); every tick of every run passes through it, and its pieces that are
# their own job (_record, _plant_step, _read_sensor, ...) are split out already.
def run_ticks(
    k0: int, k1: int, ist: np.ndarray, fst: np.ndarray,
    reference: np.ndarray, trial: np.ndarray, payload_host: np.ndarray, controller: int,
    rearm: bool,
    info: np.ndarray, info_len: np.ndarray, exc: np.ndarray, exc_on: np.ndarray,
    foreign_id: np.ndarray, foreign_len: np.ndarray, foreign: np.ndarray,
    plant: tuple, valve_offset: float, sensor: tuple, noise: np.ndarray, line: np.ndarray,
    table: np.ndarray, node: int, host: int, hostv: np.ndarray, rx: int, rxv: np.ndarray,
    rxb: np.ndarray,
    cmd: np.ndarray, cmd_len: np.ndarray, voided: np.ndarray,
    fid: np.ndarray, ftick: np.ndarray, flen: np.ndarray, fown: np.ndarray, fdata: np.ndarray,
) -> tuple[int, int]:  # fmt: skip
    """Ticks ``k0 .. k1-1``; (:data:`OK` | :data:`COLLAPSED` | :data:`FULL`, the tick reached).

    The foreign frames (``foreign_id``...) are seen at tick ``k0`` before the
    host's.  ``plant``: the pair, the valve's and the rod's constants and the
    integrator's (see :func:`_plant_step`); ``sensor``: (delay, noise on,
    quantum), ``noise`` the draws; ``node``, ``host``, ``rx``: addresses of the
    C firmware's node and host driver and of the bridge's C receiver, with
    byte views ``hostv``, ``rxv``; ``rxb``: the firmware's receive records.
    """
    capacity = fid.shape[0]
    for k in range(k0, k1):
        if ist[I_FRAMES] + 32 + foreign_id.shape[0] > capacity:
            return FULL, k
        count = 0
        if k == k0:
            for i in range(foreign_id.shape[0]):
                count = _to_firmware(rxb, count, foreign_id[i], foreign[i], foreign_len[i])
        # ---- host
        safe = rearm and ist[I_FW_STATE] == STATE_SAFE
        enable, rearming, since, pulse, retry = rearm_step(
            safe, ist[I_REARMING] != 0, ist[I_SINCE_PULSE]
        )
        ist[I_REARMING] = 1 if rearming else 0
        ist[I_SINCE_PULSE] = since
        ist[I_REARMS] += pulse
        ist[I_RETRIES] += retry
        i = _record(fid, ftick, flen, fown, ist, SETPOINT_ID, k, SP_LEN, 1)
        pack_setpoint(fdata[i], 0, 1 if enable else 0, trial[k], controller, reference[k])
        protect_in(table, SP_CRC, fdata[i], 0, SP_LEN, ist[I_SP_COUNTER])
        ist[I_SP_COUNTER] = (ist[I_SP_COUNTER] + 1) & 0x0F
        ist[I_SP_SENT] += 1
        count = _to_firmware(rxb, count, SETPOINT_ID, fdata[i], SP_LEN)
        i = _record(fid, ftick, flen, fown, ist, EXPERIMENT_ID, k, EXP_LEN, 1)
        pack_experiment(fdata[i], 0, k, payload_host[k])
        protect_in(table, EXP_CRC, fdata[i], 0, EXP_LEN, ist[I_EXP_COUNTER])
        ist[I_EXP_COUNTER] = (ist[I_EXP_COUNTER] + 1) & 0x0F
        count = _to_firmware(rxb, count, EXPERIMENT_ID, fdata[i], EXP_LEN)
        (announced,) = unpack_payload(fdata[i], 0)  # what the bridge's listener reads
        if k % INFO_EVERY == 0:
            for j in range(info.shape[0]):
                i = _record(fid, ftick, flen, fown, ist, EXPERIMENT_INFO_ID, k, info_len[j], 1)
                fdata[i, :] = info[j]
                protect_in(table, INFO_CRC, fdata[i], 0, info_len[j], ist[I_INFO_COUNTER])
                ist[I_INFO_COUNTER] = (ist[I_INFO_COUNTER] + 1) & 0x0F
                count = _to_firmware(rxb, count, EXPERIMENT_INFO_ID, fdata[i], info_len[j])
        if k < exc_on.shape[0] and exc_on[k]:
            i = _record(fid, ftick, flen, fown, ist, EXCITATION_ID, k, EXC_LEN, 1)
            fdata[i, :] = exc[k]
            protect_in(table, EXC_CRC, fdata[i], 0, EXC_LEN, ist[I_EXC_COUNTER])
            ist[I_EXC_COUNTER] = (ist[I_EXC_COUNTER] + 1) & 0x0F
            count = _to_firmware(rxb, count, EXCITATION_ID, fdata[i], EXC_LEN)
        if k == k0:  # the recorder sees them after the host's own frames
            for j in range(foreign_id.shape[0]):
                i = _record(fid, ftick, flen, fown, ist, foreign_id[j], k, foreign_len[j], 0)
                fdata[i, :] = foreign[j]
        # ---- plant (BridgeNode.tick)
        got, volts = _bridge_commands(ist, cmd, cmd_len, rx, rxv, voided)
        if got:
            fst[F_VOLTAGE] = volts
        without, timed_out, expired = valve_watchdog(
            got, ist[I_STARTED] != 0, ist[I_WITHOUT], ist[I_TIMED_OUT] != 0
        )
        ist[I_WITHOUT] = without
        ist[I_TIMED_OUT] = 1 if timed_out else 0
        if expired:
            ist[I_TIMEOUTS] += 1
            fw_e2e_rx_lost(voidptr(rx))
        if timed_out:
            fst[F_VOLTAGE] = 0.0
        if ist[I_STARTED] == 0:  # first tick: the initial state, nothing integrated
            ist[I_STARTED] = 1
            ist[I_CONTACT] = 0
        else:
            volts = fst[F_VOLTAGE] + valve_offset if valve_offset else fst[F_VOLTAGE]
            if not _plant_step(ist, fst, volts, fst[F_ANNOUNCED], plant):
                return COLLAPSED, k
        fst[F_ANNOUNCED] = announced
        fst[F_REPORTED] = _read_sensor(ist, fst[F_Y], sensor, noise, line)
        i = _record(fid, ftick, flen, fown, ist, PLANT_FEEDBACK_ID, k, FB_LEN, 0)
        pack_feedback(fdata[i], 0, ist[I_TIMED_OUT], ist[I_CONTACT], 0,
                      clamp(fst[F_REPORTED], POS_LIMITS), clamp(fst[F_Y + 2], PA_LIMITS),
                      clamp(fst[F_Y + 3], PB_LIMITS))  # fmt: skip
        protect_in(table, FB_CRC, fdata[i], 0, FB_LEN, ist[I_FB_COUNTER])
        ist[I_FB_COUNTER] = (ist[I_FB_COUNTER] + 1) & 0x0F
        count = _to_firmware(rxb, count, PLANT_FEEDBACK_ID, fdata[i], FB_LEN)
        # ---- firmware
        n_tx = fw_host_tick(voidptr(node), voidptr(host), voidptr(rxb.ctypes.data), count, 1)
        seen_vc = False
        seen_st = False
        for j in range(n_tx):
            at = HOST_TX + j * REC
            frame_id = int(hostv[at]) | (int(hostv[at + 1]) << 8)
            n = hostv[at + 2]
            i = _record(fid, ftick, flen, fown, ist, frame_id, k, n, 0)
            for b in range(8):
                fdata[i, b] = hostv[at + 3 + b] if b < n else 0
            if frame_id == VALVE_COMMAND_ID:
                seen_vc = True
                c = ist[I_N_CMD]
                if c < cmd.shape[0]:
                    cmd[c, :] = fdata[i]
                    cmd_len[c] = n
                    ist[I_N_CMD] = c + 1
            elif frame_id == CONTROLLER_STATUS_ID:
                seen_st = True
                if n == ST_LEN and fdata[i, 0] == crc_in(table, ST_CRC, fdata[i], 0, ST_LEN):
                    (state,) = unpack_state(fdata[i], 0)
                    ist[I_FW_STATE] = state
        ist[I_LATE] += (0 if seen_vc else 1) + (0 if seen_st else 1)
    return OK, k1
