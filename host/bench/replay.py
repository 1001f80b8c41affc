"""Replay a lock-step bench trace into the C firmware alone, and compare every frame it sends.

In lock-step each tick's traffic is fixed: the host's frames, the XCP exchange
staged or confirmed between two ticks, PLANT_FEEDBACK, then the firmware's
VALVE_COMMAND and CONTROLLER_STATUS.  :func:`replay` cuts a trace into ticks at
each CONTROLLER_STATUS, boots the replay harness (firmware_c/test/replay.c) on
the scenario's starting set, hands it each tick's XCP packets (answered at once,
before the tick, as the adapter did) and received frames, ticks it, runs its DAQ
events (a ``--measure`` run's DTOs), and compares every response, every frame
sent and every DTO with the trace.  Equal frames at every tick
mean the C firmware in the loop would have produced this very trace: it is the
same closed loop.  Built with the sanitizers, the harness runs the whole
firmware under ASan and UBSan with every report fatal.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import dbc
from dbc.experiment import ExperimentListener
from firmware_model.params import pack_image
from host.analysis.metrics import clock_of
from host.analysis.trace import Record, read
from host.base.errors import BenchError, InputError
from host.scenarios.scenario import Scenario, initial_params, scenario_hash

FIRMWARE_SENDS = (dbc.VALVE_COMMAND_ID, dbc.CONTROLLER_STATUS_ID, dbc.CONTROLLER_TIMING_ID)
TIMEOUT_S = 600.0


@dataclass
class ReplayResult:
    ticks: int
    frames_compared: int
    xcp_compared: int
    mismatch: str | None
    """The first difference (tick, frame, both contents), None if every frame was equal."""
    sanitized: bool
    sanitizer_report: str | None
    """The harness's stderr when it failed (a sanitizer report aborts it), else None."""
    dtos_compared: int = 0
    """XCP DAQ DTOs of the trace (a ``--measure`` run's), each compared with the C's."""

    @property
    def ok(self) -> bool:
        return self.mismatch is None and self.sanitizer_report is None

    def as_dict(self) -> dict[str, object]:
        return {
            "ticks": self.ticks,
            "frames_compared": self.frames_compared,
            "xcp_compared": self.xcp_compared,
            "dtos_compared": self.dtos_compared,
            "identical": self.mismatch is None,
            "mismatch": self.mismatch,
            "sanitized": self.sanitized,
            "sanitizer_report": self.sanitizer_report,
        }


def _ticks(records: list[Record]) -> tuple[list[list[Record]], list[Record]]:
    """The records cut after each CONTROLLER_STATUS, and what follows the last one."""
    ticks: list[list[Record]] = []
    cur: list[Record] = []
    for rec in records:
        cur.append(rec)
        if rec.can_id == dbc.CONTROLLER_STATUS_ID:
            ticks.append(cur)
            cur = []
    return ticks, cur


def _is_response(rec: Record) -> bool:
    """An XCP_SLAVE frame that answers a command (RES, ERR, EV, SERV), not a DTO."""
    return rec.can_id == dbc.XCP_SLAVE_ID and len(rec.data) > 0 and rec.data[0] >= 0xFC


def _is_dto(rec: Record) -> bool:
    return rec.can_id == dbc.XCP_SLAVE_ID and len(rec.data) > 0 and rec.data[0] < 0xFC


def offers_daq(records: list[Record]) -> bool:
    """Whether the slave that made the trace offered DAQ: its first CONNECT answer says so."""
    last_cmd = b""
    for r in records:
        if r.can_id == dbc.XCP_MASTER_ID:
            last_cmd = r.data
        elif _is_response(r) and last_cmd[:1] == b"\xff" and r.data[:1] == b"\xff":
            return len(r.data) > 1 and bool(r.data[1] & 0x04)
    return False


def _input(boot: bytes, ticks: list[list[Record]], tail: list[Record], daq: bool) -> str:
    lines = [f"P {boot.hex()}", f"D {int(daq)}"]
    for group in [*ticks, tail]:
        lines += [f"X {r.data.hex()}" for r in group if r.can_id == dbc.XCP_MASTER_ID]
        if group is tail:
            break
        for r in group:
            if r.can_id in FIRMWARE_SENDS or r.can_id in (dbc.XCP_MASTER_ID, dbc.XCP_SLAVE_ID):
                continue
            lines.append(f"F {r.can_id:x} {len(r.data):x} {r.data.hex()}")
        lines.append("T")
    return "\n".join(lines) + "\n"


def check_lockstep(records: list[Record]) -> None:
    """InputError unless the trace is a lock-step run's: a replay feeds the C the frames of
    each 10 ms tick, and a real-time trace's frames are on the wall clock, not on ticks."""
    if records and clock_of(records) != "lockstep":
        raise InputError(
            "replay needs a lock-step trace (every plant sample on the 10 ms grid); this one "
            "was recorded on the wall clock (run --clock realtime or --processes): record it "
            "with `pneubench run --epoch 0`"
        )


def check_experiment(records: list[Record], scenario_hash: int) -> None:
    """The trace must be this scenario's run (its EXPERIMENT_INFO hash); ValueError if not."""
    listener = ExperimentListener()
    listener.take_all((r.can_id, r.data) for r in records if r.can_id == dbc.EXPERIMENT_INFO_ID)
    if listener.hash is None:
        raise InputError("the trace has no EXPERIMENT_INFO: it is not a bench run's trace")
    if listener.hash != scenario_hash:
        raise InputError(
            f"the trace is of scenario hash 0x{listener.hash:08X} "
            f"({listener.name or 'unnamed'}), not this scenario's 0x{scenario_hash:08X}"
        )


def replay(trace: Path, scenario: Scenario, harness: Path, *, sanitized: bool) -> ReplayResult:
    """Replay ``trace`` (a lock-step run of ``scenario``) through ``harness`` and compare."""

    records = read(trace)
    check_lockstep(records)
    check_experiment(records, scenario_hash(scenario))
    ticks, tail = _ticks(records)
    if not ticks:
        raise InputError(f"{trace}: no CONTROLLER_STATUS: the firmware never ticked in it")
    boot = bytes(pack_image(initial_params(scenario)))
    try:
        r = subprocess.run(
            [str(harness)],
            input=_input(boot, ticks, tail, offers_daq(records)),
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
            check=False,
        )
    except OSError as exc:
        raise BenchError(f"{harness}: {exc}") from None
    # a sanitizer report aborts the harness (-fno-sanitize-recover); any stderr is a report
    report = r.stderr.strip() or (f"exit status {r.returncode}" if r.returncode else None)
    out = r.stdout.splitlines()
    responses = [ln[2:] for ln in out if ln.startswith("R ") and ln != "R -"]
    want_responses = [r.data.hex() for group in [*ticks, tail] for r in group if _is_response(r)]
    dtos = [ln[2:] for ln in out if ln.startswith("Q ")]
    want_dtos = [r.data.hex() for group in [*ticks, tail] for r in group if _is_dto(r)]
    mismatch = None
    if responses != want_responses:
        mismatch = f"XCP responses differ: C {len(responses)}, trace {len(want_responses)}"
        for i, (a, b) in enumerate(zip(responses, want_responses, strict=False)):
            if a != b:
                mismatch = f"XCP response {i}: C {a}, trace {b}"
                break
    if mismatch is None and dtos != want_dtos:
        mismatch = f"DAQ DTOs differ: C {len(dtos)}, trace {len(want_dtos)}"
        for i, (a, b) in enumerate(zip(dtos, want_dtos, strict=False)):
            if a != b:
                mismatch = f"DTO {i}: C {a}, trace {b}"
                break
    sent: list[list[str]] = [[]]
    for ln in out:
        if ln.startswith("O "):
            _, can_id, length, data = (ln.split(" ") + [""])[:4]
            sent[-1].append(f"{int(can_id, 16):03X}#{data}")
        elif ln == "E":
            sent.append([])
    compared = 0
    for k, group in enumerate(ticks):
        want = [f"{r.can_id:03X}#{r.data.hex()}" for r in group if r.can_id in FIRMWARE_SENDS]
        got = sent[k] if k < len(sent) else []
        if got != want and mismatch is None:
            mismatch = f"tick {k}: C sent {got}, the trace holds {want}"
        compared += len(want)
    return ReplayResult(
        ticks=len(ticks),
        frames_compared=compared,
        xcp_compared=len(want_responses),
        dtos_compared=len(want_dtos),
        mismatch=mismatch,
        sanitized=sanitized,
        sanitizer_report=report,
    )
