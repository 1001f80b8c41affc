"""The firmware's main loop body: one :meth:`FirmwareNode.tick` per 100 Hz period.

Per tick, in this order (the bench calls it after the plant sent PLANT_FEEDBACK):

1. calibration: ``CalibrationSource.take_commit()``; a returned parameter set is
   active for this whole tick and after (all or nothing);
2. drain the CAN driver; validate every frame (length, CRC, alive counter,
   signal range, plausible rate of change); keep the newest valid PLANT_FEEDBACK,
   SETPOINT and EXCITATION; count each rejection by reason;
3. state machine (below);
4. control step of the active law in RUN, plus the host's identification
   excitation while it is fresh (EXCITATION, below); 0 V in every other state;
5. transmit VALVE_COMMAND (applied by the plant during the next period), then
   CONTROLLER_STATUS; once a second, CONTROLLER_TIMING when the runtime keeps
   task timing (:meth:`FirmwareNode.enable_timing`, a node process on a timer);
6. after the last sample of a trial, the learning ILC's update of its stored
   trial (once the command is out, so it does not delay it).

State machine (NodeState values of the DBC)::

    INIT  --first valid PLANT_FEEDBACK-------------------------------> READY
    READY --Enable=1, fresh valid feedback, setpoint not timed out---> RUN
    RUN   --Enable=0---------------------------------------------------> READY
    RUN   --no valid feedback for fb_timeout_periods periods----------> SAFE
    RUN   --no valid SETPOINT for sp_timeout_periods periods----------> SAFE
    SAFE  --reenable_frames consecutive periods with valid feedback AND
            Enable seen 0 in a valid SETPOINT since entering SAFE------> READY
    any   --active parameter set outside the table's limits------------> FAULT (latched)

Re-enable rule: leaving SAFE is never automatic into RUN; the host must show
Enable = 0 (then 1 again, which READY turns into RUN).  In SAFE, READY, INIT and
FAULT the valve command is 0 V (closed centre: holds position) and the control
laws are not stepped (integrators and learning frozen); entering RUN from READY
resets the selected law (the learning ILC keeps its stored trial, which only
power-on and a new lilc_trial_len clear).  In RUN, a period without fresh valid
feedback (before the timeout) holds the previous command and does not step the
law.  The learning ILC learns only from a trial without a fault: a SAFE entry,
a period outside RUN, a stale, rejected or missing feedback or setpoint, a valve
timeout at the plant, or saturation beyond lilc_sat_pct freezes that trial (and
a parameter set on which its learning would diverge at DC freezes every one).

Alive counter rule (per received message, once per period: :class:`e2e.Receiver`,
the twin of ``dbc.e2e.Receiver``): delta = (counter - reference) mod 16 against
the last *accepted* frame; accepted when the period's frames advanced the
counter by the periods elapsed since then, or one less (ahead: a replay or a
reorder; behind: stale), 0 a repetition (a different payload under the
reference's counter voids the period); a refused frame never moves the
reference.  After power-on the first frame is accepted with any counter; after
a feedback, setpoint or excitation timeout the first good frame only
re-establishes the reference.
Rate rule (PLANT_FEEDBACK only): |position - last valid position| must not exceed
max_step_um * delta; the reference is cleared on a feedback timeout.  The
re-enable count is of *periods* with a valid feedback frame and no refused one.

Excitation (EXCITATION, ``pneubench identify``): a valid frame (length, CRC,
alive counter, |voltage| <= exc_limit_mv, else rejected as out of range) sets
the voltage added to the law's output before the valve saturation, in RUN
only; the law itself never sees it (its state is its own output).  With no
valid frame for exc_timeout_periods periods the excitation drops to 0 V and
the next experiment's first frame only resynchronises the alive counter.
VALVE_COMMAND.ExcitationApplied says whether the command sent includes it.

Pure: standard library only, integers only; no I/O beyond the CAN driver given.
"""

from __future__ import annotations

from typing import Protocol

from firmware_model import codec, e2e
from firmware_model.codec import (  # FaultFlags bits, re-exported for the node's users
    FAULT_CAL_REJECTED,
    FAULT_FB_TIMEOUT,
    FAULT_LEARNING_FROZEN,
    FAULT_NVM_DEFAULTS,
    FAULT_OVERRUN,
    FAULT_PARAMS_INVALID,
    FAULT_SP_TIMEOUT,
)
from firmware_model.controllers import (
    CTRL_ILC,
    CTRL_IT2_FUZZY,
    CTRL_LEARNING_ILC,
    CTRL_PID,
    CTRL_TS_OBSERVER,
    Ilc58,
    It2Fuzzy,
    LearningIlc,
    Pid,
    TsObserver,
)
from firmware_model.fixedpoint import clamp, div_round, ssat
from firmware_model.hal import CanDriver, CanFrame
from firmware_model.params import Params, default_params, range_error
from firmware_model.timing import TaskTiming

# NodeState values: a twin of the DBC's value table (dbc.enums.NodeState), tested equal
STATE_INIT = 0
STATE_READY = 1
STATE_RUN = 2
STATE_SAFE = 3
STATE_FAULT = 4
STATE_NAMES = ("INIT", "READY", "RUN", "SAFE", "FAULT")


# rejection reasons, index into FirmwareNode.rejections (the E2E checks' codes first)
REJ_LENGTH = e2e.REJ_LENGTH
REJ_CRC = e2e.REJ_CRC
REJ_COUNTER = e2e.REJ_COUNTER
REJ_RANGE = 3
REJ_RATE = 4
REJECT_REASONS = ("length", "crc", "counter", "range", "rate")
"""Rejection reasons by index, the order of :attr:`FirmwareNode.rejections`."""

COUNTER_MAX_DELTA = e2e.COUNTER_MAX_DELTA

AGE_MAX = 255
"""Period counters since the last valid frame saturate here (uint8)."""
VALID_RUN_MAX = 255

REJECTED_FRAMES_MAX = 255
TIMEOUT_COUNT_MAX = 63
OVERRUN_COUNT_MAX = 63
RECEIVED_IDS = frozenset(
    {codec.PLANT_FEEDBACK_FRAME_ID, codec.SETPOINT_FRAME_ID, codec.EXCITATION_FRAME_ID}
)
"""The frames the node takes from its driver; every other id is counted in
``ignored_frames`` (the XCP slave's frames are its program's, answered before the node).
An MCU sets its CAN controller's acceptance filter to these and the XCP master's id."""


class CalibrationSource(Protocol):
    """What the node needs from the calibration (XCP / NVM) side."""

    def take_commit(self) -> Params | None:
        """A newly committed, validated parameter set, or None; called once per tick."""
        ...

    def fault_flags(self) -> int:
        """FaultFlags bits the calibration side owns: bit2 NVM defaults, bit3 commit rejected."""
        ...


class FirmwareNode:
    """The position controller node.

    Parameters
    ----------
    driver : CanDriver
        The CAN peripheral driver (send a frame, take received frames).
    params : Params, optional
        Initial calibration; the table's defaults if None.  Out of range: ValueError.
    calibration : CalibrationSource, optional
        Source of calibration commits and of its own fault flags.

    Readable attributes: ``state``, ``active_controller``, ``fault_flags``,
    ``rejections`` (list by reason, see REJECT_REASONS), ``rejected_total``,
    ``timeout_count``, ``overrun_count``, ``u_mv`` (last valve command),
    ``e_um`` (last tracking error), ``ticks``, ``ignored_frames``,
    ``tx_failures``, ``timing_reports`` (CONTROLLER_TIMING frames sent).
    :mod:`firmware_model.measurements` lists what XCP DAQ can read of it.
    """

    def __init__(
        self,
        driver: CanDriver,
        params: Params | None = None,
        calibration: CalibrationSource | None = None,
    ) -> None:
        params = default_params() if params is None else params
        bad = range_error(params)
        if bad is not None:
            raise ValueError(f"parameter {bad}={getattr(params, bad)} is outside its limits")
        self.driver = driver
        self.calibration = calibration
        self.params = params
        self.ilc = Ilc58(params)
        self.pid = Pid(params)
        self.lilc = LearningIlc(params)
        self.it2 = It2Fuzzy(params)
        self.tso = TsObserver(params)
        self.laws = (self.ilc, self.pid, self.lilc, self.it2, self.tso)
        """The laws by ControllerSelect code (CTRL_*)."""
        self._feedback_laws: dict[int, Ilc58 | Pid | It2Fuzzy | TsObserver] = {
            CTRL_ILC: self.ilc,
            CTRL_PID: self.pid,
            CTRL_IT2_FUZZY: self.it2,
            CTRL_TS_OBSERVER: self.tso,
        }
        """The laws whose step takes the error alone."""
        self.timing: TaskTiming | None = None
        self.trigger_frame = 0
        self.reset()

    # ------------------------------------------------------------------ setup
    def reset(self) -> None:
        """Power-on state: INIT, counters zero, laws reset."""
        self.state = STATE_INIT
        self.active_controller = CTRL_ILC
        self.rejections = [0, 0, 0, 0, 0]
        self.rejected_total = 0
        self.timeout_count = 0
        self.overrun_count = 0
        self.ignored_frames = 0
        self.tx_failures = 0
        self.ticks = 0
        self.fault_flags = 0
        self._overrun_pending = False
        self._rx_fb = e2e.Receiver(codec.PLANT_FEEDBACK_FRAME_ID, codec.PLANT_FEEDBACK_LENGTH)
        self._rx_sp = e2e.Receiver(codec.SETPOINT_FRAME_ID, codec.SETPOINT_LENGTH)
        self._tx_counter_vc = 0
        self._tx_counter_st = 0
        self.fb_age = AGE_MAX  # periods since the last valid feedback
        self.sp_age = AGE_MAX
        self.pos_um = 0  # newest valid rod position
        self._pos_ref_um: int | None = None  # reference of the rate check
        self._rx_fb_last = -1  # counter of the last accepted feedback frame (rate check's delta)
        self.sp_um = 0
        self.enable = 0
        self.trial_start = 0
        self.select = CTRL_ILC
        self.valid_run = 0  # consecutive periods with valid feedback and no refused frame
        self.enable_seen_low = False
        self.u_mv = 0
        self.u_uv = 0
        self.e_um = 0
        self.valve_timeout = 0
        self.pressure_a = 0
        self.pressure_b = 0
        self._tx_counter_tm = 0
        self.timing_reports = 0  # CONTROLLER_TIMING frames sent (the DAQ's timing event)
        self._rx_exc = e2e.Receiver(codec.EXCITATION_FRAME_ID, codec.EXCITATION_LENGTH)
        self._exc_fresh = False
        self.exc_age = AGE_MAX  # periods since the last valid EXCITATION
        self.exc_uv = 0
        self.exc_applied = 0
        if self.timing is not None:
            self.timing = TaskTiming()
        for law in self.laws:
            law.reset()
        self.lilc.forget()  # RAM at power-on: no stored trial

    def enable_timing(self, *, trigger_frame: bool) -> None:
        """Run on a timer of its own: keep task timing and send CONTROLLER_TIMING each second.

        ``trigger_frame``: the control step runs on each PLANT_FEEDBACK arrival
        rather than on the timer (reported in the frame).
        """
        self.timing = TaskTiming()
        self.trigger_frame = int(trigger_frame)

    def note_timing(self, period_err_us: int, reply_us: int) -> None:
        """The timer's figures for the coming tick: its lateness and the last reply latency."""
        if self.timing is not None:
            self.timing.note(period_err_us, reply_us)

    @property
    def rejections_by_reason(self) -> dict[str, int]:
        return dict(zip(REJECT_REASONS, self.rejections, strict=True))

    def note_overrun(self) -> None:
        """The bench's clock reports that this tick started late (counted, reported)."""
        if self.overrun_count < OVERRUN_COUNT_MAX:
            self.overrun_count += 1
        self._overrun_pending = True

    def apply_params(self, params: Params) -> None:
        """Make ``params`` the active set (laws re-derive coefficients, keep state).

        A set outside the table's limits cannot come through a validated commit;
        if it does, the node latches FAULT (0 V) rather than run on it.
        """
        if range_error(params) is not None:
            self.state = STATE_FAULT
            return
        self.params = params
        self.ilc.init(params)
        self.pid.init(params)
        self.lilc.init(params)  # keeps the stored trial unless lilc_trial_len changed
        self.it2.init(params)
        self.tso.init(params)

    # ------------------------------------------------------------------ rx
    def _reject(self, reason: int) -> None:
        self.rejections[reason] += 1
        if self.rejected_total < REJECTED_FRAMES_MAX:
            self.rejected_total += 1

    def _use_feedback(self, data: bytes, delta: int) -> bool:
        """Range and rate checks of a feedback frame the E2E receiver accepted; keep it if valid."""
        m = codec.plant_feedback_unpack(data)
        if (
            m.rod_position > codec.ROD_POSITION_RAW_MAX
            or m.pressure_a > codec.PRESSURE_RAW_MAX
            or m.pressure_b > codec.PRESSURE_RAW_MAX
        ):
            self._reject(REJ_RANGE)
            return False
        pos_um = m.rod_position - codec.POSITION_OFFSET_UM
        ref = self._pos_ref_um
        if ref is not None and abs(pos_um - ref) > self.params.max_step_um * delta:
            self._reject(REJ_RATE)
            return False
        self._pos_ref_um = pos_um
        self.pos_um = pos_um
        self.valve_timeout = m.valve_timeout
        self.pressure_a = m.pressure_a
        self.pressure_b = m.pressure_b
        return True

    def _use_setpoint(self, data: bytes) -> bool:
        """Range check of a setpoint frame the E2E receiver accepted; keep it if valid."""
        m = codec.setpoint_unpack(data)
        if (
            m.controller_select > codec.CONTROLLER_SELECT_RAW_MAX
            or m.position_setpoint > codec.ROD_POSITION_RAW_MAX
        ):
            self._reject(REJ_RANGE)
            return False
        self.sp_um = m.position_setpoint - codec.POSITION_OFFSET_UM
        self.enable = m.enable
        self.select = m.controller_select
        # TrialStart is latched until the control step of this tick consumes it
        self.trial_start |= m.trial_start
        if m.enable == 0:
            self.enable_seen_low = True
        return True

    def _use_excitation(self, data: bytes) -> None:
        """Range check of an excitation frame the E2E receiver accepted; keep it if valid."""
        mv = codec.excitation_unpack(data).excitation_voltage
        if not codec.excitation_excitation_voltage_is_in_range(mv) or abs(mv) > (
            self.params.exc_limit_mv
        ):
            self._reject(REJ_RANGE)
            return
        self.exc_uv = mv * 1000
        self._exc_fresh = True

    # ------------------------------------------------------------------ tick
    def tick(self, new_period: bool = True) -> None:
        """One 100 Hz period (see the module docstring for the order of work).

        ``new_period`` False: a second tick in the period that had one (the
        frame trigger: a position frame after the watchdog's tick); the same
        step, but the E2E receivers do not count a period and nothing is sent:
        the period's VALVE_COMMAND and CONTROLLER_STATUS went out with its
        first tick, and a second pair, two counts ahead in one period, would
        be refused as ahead of time by the plant and the host (the C's
        ``fw_node_tick_same_period``).  The step's command goes out with the
        next period's tick.
        """
        self._take_commit()
        fb_ok, sp_ok, fb_bad, fb_frames = self._receive(new_period)
        fb_timed_out, sp_timed_out = self._age(fb_ok, sp_ok)
        self._age_excitation()
        state = self._next_state(fb_ok, fb_timed_out, sp_timed_out)
        self.state = state
        if state == STATE_RUN:
            self._control(fb_bad or not sp_ok or self.valve_timeout != 0)
        else:
            self._hold_zero(state)
        self.trial_start = 0
        self.fault_flags = self._flags(fb_timed_out, sp_timed_out)
        self.ticks += 1
        if new_period:
            self._transmit()
        self.lilc.run_due_update()  # the learning ILC's trial-end update, once the command is out
        if self.timing is not None and self.timing.close_tick(fb_frames):
            self._transmit_timing()

    def _take_commit(self) -> None:
        """Step 1: a committed parameter set becomes active for this whole tick."""
        cal = self.calibration
        if cal is not None:
            new = cal.take_commit()
            if new is not None:
                self.apply_params(new)

    def _receive(self, new_period: bool) -> tuple[bool, bool, bool, int]:
        """Step 2: check every frame taken from the driver, one period per message.

        Returns whether a valid PLANT_FEEDBACK and a valid SETPOINT arrived,
        whether a feedback frame was refused, and how many valid feedback
        frames the period held.
        """
        fb: list[bytes] = []
        sp: list[bytes] = []
        exc: list[bytes] = []
        for frame in self.driver.receive():
            cid = frame.can_id
            if cid not in RECEIVED_IDS:
                self.ignored_frames += 1  # XCP and foreign ids: not ours
            elif cid == codec.PLANT_FEEDBACK_FRAME_ID:
                fb.append(frame.data)
            elif cid == codec.SETPOINT_FRAME_ID:
                sp.append(frame.data)
            else:
                exc.append(frame.data)
        accepted, refused = self._rx_fb.period(fb, new_period)
        for reason in refused:
            self._reject(reason)
        fb_bad = bool(refused)
        fb_frames = 0
        last = self._rx_fb_last
        for data in accepted:
            counter = data[1] & 0x0F
            delta = (counter - last) & 0x0F if last >= 0 else 1
            last = counter
            if self._use_feedback(data, delta):
                fb_frames += 1
            else:
                fb_bad = True
        self._rx_fb_last = last
        accepted, refused = self._rx_sp.period(sp, new_period)
        for reason in refused:
            self._reject(reason)
        sp_ok = False
        for data in accepted:
            sp_ok = self._use_setpoint(data) or sp_ok
        accepted, refused = self._rx_exc.period(exc, new_period)
        for reason in refused:
            self._reject(reason)
        for data in accepted:
            self._use_excitation(data)
        fb_ok = fb_frames > 0
        if fb_ok and not fb_bad:
            if self.valid_run < VALID_RUN_MAX:
                self.valid_run += 1
        else:
            self.valid_run = 0
        return fb_ok, sp_ok, fb_bad, fb_frames

    def _age(self, fb_ok: bool, sp_ok: bool) -> tuple[bool, bool]:
        """Periods since the last valid feedback and setpoint; whether each has timed out.

        The period a message times out, its E2E receiver is told (the next good
        frame only re-establishes the counter reference).
        """
        p = self.params
        if fb_ok:
            self.fb_age = 0
        elif self.fb_age < AGE_MAX:
            self.fb_age += 1
            if self.fb_age == p.fb_timeout_periods:
                self._rx_fb.lost()
                self._rx_fb_last = -1
        if sp_ok:
            self.sp_age = 0
        elif self.sp_age < AGE_MAX:
            self.sp_age += 1
            if self.sp_age == p.sp_timeout_periods:
                self._rx_sp.lost()
        fb_timed_out = self.fb_age >= p.fb_timeout_periods
        if fb_timed_out:
            self._pos_ref_um = None  # a later frame starts afresh: no rate reference
        return fb_timed_out, self.sp_age >= p.sp_timeout_periods

    def _age_excitation(self) -> None:
        """The excitation is fresh for exc_timeout_periods periods after a valid frame."""
        if self._exc_fresh:
            self.exc_age = 0
            self._exc_fresh = False
        elif self.exc_age < AGE_MAX:
            self.exc_age += 1
            if self.exc_age == self.params.exc_timeout_periods:
                self._rx_exc.lost()  # the next experiment's first frame resynchronises
        if self.exc_age >= self.params.exc_timeout_periods:
            self.exc_uv = 0

    def _next_state(self, fb_ok: bool, fb_timed_out: bool, sp_timed_out: bool) -> int:
        """Step 3: the state machine of the module docstring."""
        state = self.state
        if state == STATE_RUN:
            if fb_timed_out or sp_timed_out:
                return self._enter_safe(fb_timed_out)
            if self.enable == 0:
                return STATE_READY
        elif state == STATE_READY:
            if self.enable and self.fb_age == 0 and not sp_timed_out:
                self.active_controller = self.select
                self.laws[self.select].reset()
                self.u_uv = 0
                return STATE_RUN
        elif state == STATE_SAFE:
            if (
                self.valid_run >= self.params.reenable_frames
                and self.enable_seen_low
                and not sp_timed_out
            ):
                return STATE_READY
        elif state == STATE_INIT:
            if fb_ok:
                return STATE_READY
        return state

    def _control(self, data_bad: bool) -> None:
        """Step 4 in RUN: the active law's step on fresh feedback, else hold the command.

        ``data_bad``: this period a feedback frame was rejected, no valid SETPOINT
        came, or the plant reported a valve command timeout; the learning ILC does
        not learn from a trial with such a period (nor from one with a stale
        period, a period outside RUN or too much saturation: see LearningIlc).
        """
        if self.fb_age != 0:
            if self.active_controller == CTRL_LEARNING_ILC:
                self.lilc.note_missing()  # stale period: hold the command
            return
        e_um = self.sp_um - self.pos_um
        sel = self.select
        if sel != self.active_controller:  # bumpless switch
            self.laws[sel].track(self.u_uv, self.e_um)
            self.active_controller = sel
        if sel == CTRL_LEARNING_ILC:
            if data_bad:  # this sample's error or command is not the cycle's
                self.lilc.invalidate_trial()
            u_uv = self.lilc.step(e_um, self.trial_start)
        else:
            u_uv = self._feedback_laws[sel].step(e_um)
        self.u_uv = u_uv  # the law's own output (what a switch takes over from)
        self.e_um = e_um
        if self.exc_age < self.params.exc_timeout_periods:
            lim = self.params.u_max_mv * 1000
            u_uv = clamp(u_uv + self.exc_uv, -lim, lim)
            self.exc_applied = 1
        else:
            self.exc_applied = 0
        self.u_mv = div_round(u_uv, 1000)

    def _hold_zero(self, state: int) -> None:
        """Step 4 outside RUN: 0 V, laws frozen; the learning ILC's trial is spoilt."""
        self.u_uv = 0
        self.u_mv = 0
        self.exc_applied = 0
        if self.active_controller == CTRL_LEARNING_ILC:
            self.lilc.invalidate_trial()  # the trial in progress saw a period without control
        if state != STATE_SAFE:
            self.active_controller = self.select

    def _flags(self, fb_timed_out: bool, sp_timed_out: bool) -> int:
        """CONTROLLER_STATUS.FaultFlags of this tick."""
        flags = 0
        if fb_timed_out:
            flags |= FAULT_FB_TIMEOUT
        if sp_timed_out:
            flags |= FAULT_SP_TIMEOUT
        if self._overrun_pending:
            flags |= FAULT_OVERRUN
            self._overrun_pending = False
        if self.active_controller == CTRL_LEARNING_ILC and self.lilc.trial_frozen:
            flags |= FAULT_LEARNING_FROZEN
        if self.state == STATE_FAULT:
            flags |= FAULT_PARAMS_INVALID
        if self.calibration is not None:
            flags |= self.calibration.fault_flags() & (FAULT_NVM_DEFAULTS | FAULT_CAL_REJECTED)
        return flags

    def _enter_safe(self, fb_timed_out: bool) -> int:
        if fb_timed_out and self.timeout_count < TIMEOUT_COUNT_MAX:
            self.timeout_count += 1
        self.enable_seen_low = False
        self.valid_run = 0
        if self.active_controller == CTRL_LEARNING_ILC:
            self.lilc.invalidate_trial()
        return STATE_SAFE

    # ------------------------------------------------------------------ tx
    def _send_protected(self, frame_id: int, data: bytearray) -> None:
        """E2E CRC into byte 0, then transmit; a refused frame counts a tx failure."""
        data[0] = e2e.crc8(frame_id, data)
        if not self.driver.send(CanFrame(frame_id, bytes(data))):
            self.tx_failures += 1

    def _transmit_timing(self) -> None:
        tm = self.timing
        assert tm is not None
        c = (self._tx_counter_tm + 1) & 0x0F
        self._tx_counter_tm = c
        self.timing_reports = (self.timing_reports + 1) & 0xFFFF_FFFF
        data = bytearray(
            codec.controller_timing_pack(
                codec.ControllerTiming(
                    0,
                    c,
                    self.trigger_frame,
                    min(div_round(tm.p99_period_us, 10), codec.TIMING_P99_RAW_MAX),
                    min(div_round(tm.max_period_us, 10), codec.TIMING_MAX_RAW_MAX),
                    min(div_round(tm.p99_reply_us, 10), codec.TIMING_P99_RAW_MAX),
                    tm.late,
                    tm.missing,
                )
            )
        )
        self._send_protected(codec.CONTROLLER_TIMING_FRAME_ID, data)

    def _transmit(self) -> None:
        c = (self._tx_counter_vc + 1) & 0x0F
        self._tx_counter_vc = c
        command = codec.ValveCommand(0, c, self.u_mv, self.exc_applied)
        data = bytearray(codec.valve_command_pack(command))
        self._send_protected(codec.VALVE_COMMAND_FRAME_ID, data)

        c = (self._tx_counter_st + 1) & 0x0F
        self._tx_counter_st = c
        data = bytearray(
            codec.controller_status_pack(
                codec.ControllerStatus(
                    0,
                    c,
                    self.state,
                    self.active_controller,
                    self.fault_flags,
                    ssat(div_round(self.e_um, 10), 16),
                    self.rejected_total,
                    self.timeout_count,
                    self.overrun_count,
                )
            )
        )
        self._send_protected(codec.CONTROLLER_STATUS_FRAME_ID, data)
