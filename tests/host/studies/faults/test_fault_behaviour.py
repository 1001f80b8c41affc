"""The behaviour issue 12 requires under faults, each measured on the bench (lock-step).

The long versions (60 s floods, 1000 calibration pushes) are in
benchmarks/faults.py, which prints docs/faults.md's figures; these runs are the
same experiments, shorter.
"""

from __future__ import annotations

import json
import math
import resource
from pathlib import Path

import pytest

import dbc
from dbc.codec import codec
from dbc.enums import FaultFlag, NodeState
from host.analysis.metrics import Series, decode
from host.analysis.trace import read
from host.interfaces.faultspec import parse
from host.scenarios.scenario import load
from host.studies.faults.crc import missed_in_frames, undetected_patterns
from host.studies.faults.run import one_run, run_faults, stale_ticks
from host.studies.faults.xcp import pushes_under_loss

RUN, SAFE, READY = int(NodeState.RUN), int(NodeState.SAFE), int(NodeState.READY)
T = dbc.PERIOD_S


def faulted(tmp_path: Path, name: str, faults: list[str], *, seed: int = 1, duration_s=None):
    """One faulted run: its metrics, per-tick series and the trace's records."""
    out = tmp_path / "-".join(f.split(":")[0] for f in faults)
    r = one_run(
        load(name, duration_s=duration_s), tuple(map(parse, faults)), seed=seed, out_dir=out
    )
    records = read(r.trace_path)
    return r.metrics, decode(records), records


def _runs(periods: list[list[int]]) -> list[tuple[int, int]]:
    return [(a, b) for a, b in periods]


# ---------------------------------------------------------------- 10 % loss
def test_ten_percent_random_loss_of_position_frames(tmp_path) -> None:
    """The loop continues, the largest settled error within 1 mm of the fault-free run, and
    every burst of three or more lost frames is one SAFE entry (30 ms after it began)."""
    r = run_faults(
        load("paper-tracking"),
        (parse("drop:p=0.1,ids=0x100"),),
        seed=3,
        out_dir=tmp_path,
        plots=False,
    )
    settled = r["tracking"]["settled_max_abs_error_m"]
    assert abs(settled["faulted"] - settled["clean"]) <= 0.001
    assert r["safe"]["final_state"] == "RUN"
    (entry,) = r["injected"].values()
    bursts = [(a, b) for a, b in entry["affected_periods"] if b - a + 1 >= 3]
    assert r["safe"]["entries"] == len(bursts) > 0
    assert r["safe"]["entries_without_fault_before"] == 0
    assert set(r["safe"]["time_to_safe_s"]["each"]) == {3 * T}
    assert r["detected"]["host"]["rearms"] == r["safe"]["entries"] == r["safe"]["recoveries"]


# ---------------------------------------------------------------- a silent plant
def _check_safe_and_recovery(s: Series, records) -> tuple[int, int]:
    """0 V in every SAFE tick; each SAFE -> READY after a resynchronising frame and 10 periods
    with a position frame, and an Enable = 0 setpoint since the SAFE entry."""
    sp = codec(dbc.SETPOINT_ID)
    enable_low = {
        round(r.t_s / T)
        for r in records
        if r.can_id == dbc.SETPOINT_ID and not sp.decode(r.data)["Enable"]
    }
    entries = recoveries = 0
    entered = None
    for k in range(1, len(s.t_s)):
        st, prev = s.state[k], s.state[k - 1]
        if st == SAFE:
            assert s.valve_v[k] == 0.0, f"valve at {s.t_s[k]} s in SAFE"
            if prev != SAFE:
                entries += 1
                entered = k
        if st == READY and prev == SAFE:
            recoveries += 1
            assert entered is not None
            assert all(not math.isnan(y) for y in s.position_m[k - 10 : k + 1])
            assert any(entered <= j < k for j in enable_low), f"no Enable = 0 before {k}"
        if prev == SAFE and st not in (SAFE, READY):
            pytest.fail(f"left SAFE to {st} at {s.t_s[k]} s")
    return entries, recoveries


@pytest.mark.slow
def test_plant_silent_at_100_random_instants(tmp_path) -> None:
    """SAFE (0 V) within 3 periods plus one every time; recovery only by the documented rule."""
    m, s, records = faulted(
        tmp_path, "paper-tracking", ["silent:node=plant,at=100,for=0.05"], duration_s=60
    )
    entries, recoveries = _check_safe_and_recovery(s, records)
    assert entries == recoveries == 100
    (entry,) = m["faults"]["faults"].values()
    assert entry["windows"] == 100
    for a, _b in entry["affected_periods"]:  # the silence began in period a
        k = round(a + 2)  # its third period without feedback
        assert SAFE in s.state[k : k + 2], f"no SAFE 3 (+1) periods after {a * T:.2f} s"


def test_a_silent_plant_freezes_the_learning(tmp_path) -> None:
    m, s, _ = faulted(
        tmp_path, "repetitive-cycle", ["silent:node=plant,at=2,for=0.05"], duration_s=8
    )
    frozen = int(FaultFlag.LEARNING_FROZEN)
    # the second trial (from 4 s) is the first the law runs from its start: it is learning
    safe_ticks = [k for k in range(len(s.t_s)) if s.state[k] == SAFE and s.t_s[k] >= 4.0]
    assert safe_ticks and all(int(s.fault_flags[k]) & frozen for k in safe_ticks)
    assert m["nodes"]["firmware"]["timeouts"] == 2


# ---------------------------------------------------------------- bit errors
CYCLIC = dbc.PROTECTED_FRAME_IDS


@pytest.mark.parametrize("frame_id", CYCLIC)
def test_every_one_and_two_bit_error_in_every_cyclic_frame_is_detected(frame_id) -> None:
    missed, total = missed_in_frames(frame_id, dbc.frame_length(frame_id), (1, 2), 4)
    assert missed == 0 and total > 0


def test_three_bit_errors_slip_through_at_the_rate_the_crc_allows(tmp_path) -> None:
    """Exhaustive count of undetected 3-bit patterns per frame length, against 2^-8, and the
    rate measured on the bench with 3-bit flips injected into the firmware's frames."""
    for n in {dbc.frame_length(i) for i in CYCLIC}:  # the CRC is affine: the length decides
        undetected, total = undetected_patterns(dbc.PLANT_FEEDBACK_ID, n, 3)
        assert 0 < undetected / total < 2 * 2**-8
    m, _, _ = faulted(tmp_path, "paper-tracking", ["bitflip:bits=3,p=0.3"], duration_s=20)
    (entry,) = m["faults"]["faults"].values()
    corrupted = entry["injected"]["corrupted"]
    crc = m["nodes"]["firmware"]["rejected"]["crc"]
    slipped = corrupted - crc
    assert corrupted > 1000 and 0 <= slipped <= 0.02 * corrupted


# ---------------------------------------------------------------- stale, repeated, replayed
@pytest.mark.parametrize(
    "fault",
    [
        "duplicate:p=0.3,ids=0x100/0x120",
        "delay:p=0.1,periods=2,ids=0x100/0x120",
        "reorder:p=0.1,ids=0x100/0x120",
        "replay:p=0.3,age=1,ids=0x100/0x120",
        "replay:p=0.3,age=15,ids=0x100/0x120",
        "replay:p=0.3,age=16,ids=0x100/0x120",
        "replay:p=0.3,age=17,ids=0x100/0x120",
        "freeze-counter:ids=0x100,from=2,to=2.5",
    ],
)
def test_stale_repeated_replayed_and_out_of_order_data_is_never_used(tmp_path, fault) -> None:
    m, s, _ = faulted(tmp_path, "paper-tracking", [fault], duration_s=6)
    assert stale_ticks(s) == 0
    (entry,) = m["faults"]["faults"].values()
    assert sum(entry["injected"].values()) > 0
    if not fault.startswith(("duplicate", "delay")):
        assert m["nodes"]["firmware"]["rejected"]["counter"] > 0


# ---------------------------------------------------------------- floods
FLOODS = [
    "flood:rate=40",
    *(f"malformed:kind={k},rate=7" for k in ("length", "remote", "extended", "fd", "error")),
    "malformed:node=plant,kind=length,rate=5",
    "malformed:node=plant,kind=extended,rate=5",
]


@pytest.mark.slow
def test_floods_at_the_rate_a_1_mbit_bus_takes_change_nothing(tmp_path) -> None:
    """75 frames per period at the firmware (a 1 Mbit/s CAN bus carries about 74 8-byte frames
    per 10 ms) and 10 at the plant: every one counted and refused, no exception, memory
    bounded, and the lock-step results those of the fault-free run."""
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    r = run_faults(
        load("paper-tracking", duration_s=10),
        tuple(parse(f) for f in FLOODS),
        seed=1,
        out_dir=tmp_path,
        plots=False,
    )
    grew_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0
    assert grew_kb < 100_000
    assert r["tracking"]["max_position_difference_m"] == 0.0
    assert r["tracking"]["clean"] == r["tracking"]["faulted"]
    assert r["safe"]["entries"] == 0
    fw, plant = r["detected"]["firmware"], r["detected"]["plant"]
    by = {}  # (node, fault, kind) -> frames injected
    for name, entry in r["injected"].items():
        kind = name.split("kind=")[1].split(",")[0] if "kind=" in name else None
        by[(entry["node"], name.split(":")[0], kind)] = entry["injected"]["injected"]
    assert fw["rejected"] == {"length": by[("firmware", "malformed", "length")]}
    assert fw["dropped"] == {
        k: by[("firmware", "malformed", k)] for k in ("remote", "extended", "fd", "error")
    }
    assert plant["rejected"] == {"length": by[("plant", "malformed", "length")]}
    assert plant["dropped"] == {"extended": by[("plant", "malformed", "extended")]}
    clean_ignored, fault_ignored = (
        json.loads(Path(p).read_text())["nodes"]["firmware"]["ignored_frames"]
        for p in (r["runs"]["clean"], r["runs"]["faulted"])
    )
    assert fault_ignored - clean_ignored == by[("firmware", "flood", None)] == 40 * 1000


# ---------------------------------------------------------------- calibration
@pytest.mark.slow
def test_calibration_pushes_with_ten_percent_of_responses_lost() -> None:
    r = pushes_under_loss(20, loss=0.1, seed=4, timeout=0.005)
    assert r["responses_lost"] > 0
    assert r["untrue_reports"] == []
    assert r["final_set_right"] and r["mixed_ticks"] == 0
    assert sum(r["outcomes"].values()) + r["outcome_unknown"] == 20


def test_the_stale_data_check_sees_a_receiver_that_takes_everything(tmp_path, monkeypatch):
    """The check above has teeth: without the counter rule, replayed data is used and seen."""
    from firmware_model import e2e as fw_e2e

    def naive(self, frames, new_period=True):  # noqa: ANN001, ANN202 - every good CRC accepted
        ok = [d for d in frames if len(d) == self.length and d[0] == fw_e2e.crc8(self.data_id, d)]
        return ok, []

    monkeypatch.setattr(fw_e2e.Receiver, "period", naive)
    _, s, _ = faulted(
        tmp_path, "paper-tracking", ["replay:p=0.3,age=15,ids=0x100/0x120"], duration_s=6
    )
    assert stale_ticks(s) > 10
