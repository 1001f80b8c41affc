"""Every late frame and deadline miss of a process run, attributed to the side that missed
(host/bench/lateness.py), from hand-built node event logs and traces: no process runs here."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from dbc import PERIOD_S
from host.analysis.trace import Record
from host.bench.lateness import (
    BENCH,
    FIRMWARE,
    KILL,
    SIDES,
    UNKNOWN,
    attribute,
    late_sends,
    scheduling_note,
)
from host.nodes.firmware import TIMER_PHASE_S
from host.nodes.host import SETPOINT_PHASE_S

EPOCH = 1_700_000_000.0
N = 200  # 2 s of periods


def trace(
    *, drop: set[tuple[int, int]] = frozenset(), shift: dict[tuple[int, int], float] | None = None
) -> list[Record]:
    """An on-time trace of N periods (stamps from the epoch): (frame id, k) dropped or shifted."""
    shift = shift or {}
    out = []
    for k in range(N):
        t = k * PERIOD_S
        for fid, phase, length in (
            (dbc.SETPOINT_ID, SETPOINT_PHASE_S, 8),
            (dbc.PLANT_FEEDBACK_ID, 0.0005, 8),
            (dbc.VALVE_COMMAND_ID, TIMER_PHASE_S + 0.0003, 4),
            (dbc.CONTROLLER_STATUS_ID, TIMER_PHASE_S + 0.0004, 8),
        ):
            if (fid, k) in drop:
                continue
            out.append(Record(t + phase + shift.get((fid, k), 0.0), fid, bytes(length)))
    return sorted(out)


def stats() -> dict[str, dict[str, Any] | None]:
    return {name: {"node": name} for name in ("log", "plant", "firmware", "host")}


def ev(k: float, kind: str, **fields: Any) -> dict[str, Any]:
    return {"t": EPOCH + k * PERIOD_S, "kind": kind, **fields}


def run(events: dict[str, list[dict[str, Any]]], records: list[Record] | None = None, **kw: Any):  # noqa: ANN201
    full = {name: events.get(name, []) for name in ("log", "plant", "firmware", "host")}
    return attribute(
        kw.pop("stats", None) or stats(),
        full,
        records if records is not None else trace(),
        epoch=EPOCH,
        duration_s=N * PERIOD_S,
        trigger="timer",
        **kw,
    )


def test_an_on_time_run_has_nothing_to_attribute() -> None:
    a = run({})
    assert a.frames == [] and a.misses == [] and a.missed_by is None and a.sides() == {}


def test_feedback_late_because_the_plant_was_not_scheduled_is_the_benches() -> None:
    # the plant woke 6 ms late at period 50 (it waited 5.5 ms to run): its feedback went out
    # late, the firmware's period 50 had none and period 51 had two
    a = run(
        {
            "plant": [ev(50, "overrun", late_ms=6.0, waited_ms=5.5, cause="not_scheduled")],
            "firmware": [
                ev(50 + 0.3, "missing", frame="PLANT_FEEDBACK"),
                ev(51 + 0.3, "late", frame="PLANT_FEEDBACK"),
            ],
        },
        trace(shift={(dbc.PLANT_FEEDBACK_ID, 50): 0.006}),
    )
    assert {f.side for f in a.frames} == {BENCH} and a.missed_by == BENCH
    assert all("the plant process not scheduled 6.0 ms" in f.cause for f in a.frames)
    assert {f.what for f in a.frames} == {"missing", "late", "late_send 6.5 ms"}
    assert [(c.node, c.kind, c.side) for c in a.misses] == [("plant", "not_scheduled", BENCH)]
    assert a.per_node("plant")["missed_by"] == BENCH


def test_a_command_late_after_the_firmwares_own_slow_step_is_the_firmwares() -> None:
    a = run(
        {
            "firmware": [ev(80 + 0.33, "slow_step", cpu_ms=4.0)],
            "plant": [ev(81, "missing", frame="VALVE_COMMAND")],
        },
        trace(shift={(dbc.VALVE_COMMAND_ID, 80): 0.004}),
    )
    assert {f.side for f in a.frames} == {FIRMWARE}
    assert "its control step took 4.0 ms of CPU" in a.frames[0].cause
    assert a.missed_by == FIRMWARE and a.misses == []  # a slow step is not the bench's miss


def test_the_firmware_process_late_without_a_wait_is_the_machines_stall_not_the_firmwares() -> None:
    a = run({"firmware": [ev(30 + 0.3, "overrun", late_ms=4.0, waited_ms=0.0, cause="machine")]})
    assert [(c.node, c.side) for c in a.misses] == [("firmware", BENCH)]
    assert a.per_node("firmware")["missed_by"] == BENCH


def test_the_firmware_process_late_after_its_own_work_is_the_firmwares_miss() -> None:
    a = run({"firmware": [ev(30 + 0.3, "overrun", late_ms=4.0, cause="own_work")]})
    assert [(c.node, c.side) for c in a.misses] == [("firmware", FIRMWARE)]


def test_a_frame_on_the_bus_in_time_but_missing_at_its_receiver_was_the_relays() -> None:
    a = run({"plant": [ev(120, "missing", frame="VALVE_COMMAND")]})
    (f,) = a.frames
    assert f.side == BENCH and "bus relay" in f.cause


def test_a_command_never_sent_with_every_process_on_time_is_the_firmwares() -> None:
    a = run(
        {"plant": [ev(121, "missing", frame="VALVE_COMMAND")]},
        trace(drop={(dbc.VALVE_COMMAND_ID, 120)}),
    )
    (f,) = a.frames
    assert f.side == FIRMWARE and "did not send it in time" in f.cause


def test_a_command_not_sent_because_its_input_was_late_takes_the_inputs_side() -> None:
    a = run(
        {
            "plant": [
                ev(60, "overrun", late_ms=9.0, waited_ms=8.0, cause="not_scheduled"),
                ev(61, "missing", frame="VALVE_COMMAND"),
            ],
            "firmware": [ev(60 + 0.3, "missing", frame="PLANT_FEEDBACK")],
        },
        trace(drop={(dbc.VALVE_COMMAND_ID, 60)}, shift={(dbc.PLANT_FEEDBACK_ID, 60): 0.009}),
    )
    assert {f.side for f in a.frames} == {BENCH}


def test_frames_after_a_kill_are_the_kills() -> None:
    a = run(
        {"firmware": [ev(k + 0.3, "missing", frame="PLANT_FEEDBACK") for k in range(101, 110)]},
        kills=[{"node": "plant", "t_s": 1.005}],
    )
    assert {f.side for f in a.frames} == {KILL} and a.missed_by is None


def test_a_node_that_left_no_figures_makes_its_frames_unknown() -> None:
    s = stats()
    s["plant"] = None
    a = run({"firmware": [ev(40 + 0.3, "missing", frame="PLANT_FEEDBACK")]}, stats=s)
    assert [f.side for f in a.frames] == [UNKNOWN] and a.no_figures == ["plant"]


def test_misses_before_the_epoch_are_counted_apart() -> None:
    a = run({"host": [ev(-20, "overrun", late_ms=3.0, cause="machine")]})
    assert a.deadline_misses == 0 and a.pre_roll_misses == 1


def test_a_stale_rejection_is_a_late_frame_and_a_crc_rejection_is_not() -> None:
    a = run(
        {
            "plant": [
                ev(70, "rejected", frame="VALVE_COMMAND", reason="counter", n=1),
                ev(90, "rejected", frame="VALVE_COMMAND", reason="crc", n=1),
            ]
        }
    )
    assert [f.what for f in a.frames] == ["rejected (counter)"]


def test_the_trace_shows_frames_sent_late_by_their_grid_moment() -> None:
    records = trace(shift={(dbc.SETPOINT_ID, 10): 0.004, (dbc.PLANT_FEEDBACK_ID, 20): 0.0012})
    assert [(round(t / PERIOD_S), f) for t, f, _ in late_sends(records, "timer")] == [
        (10, "SETPOINT"),
    ]  # fmt: skip


@given(
    st.lists(
        st.tuples(
            st.integers(0, N - 1),
            st.sampled_from(["plant", "host", "firmware"]),
            st.sampled_from(["not_scheduled", "machine", "waited", "skipped"]),
        ),
        max_size=8,
    ),
    st.lists(
        st.tuples(
            st.integers(1, N - 1),
            st.sampled_from(
                [
                    ("firmware", "PLANT_FEEDBACK"),
                    ("host", "CONTROLLER_STATUS"),
                    ("plant", "VALVE_COMMAND"),
                    ("host", "PLANT_FEEDBACK"),
                ]
            ),
            st.sampled_from(["missing", "late"]),
        ),
        max_size=12,
    ),  # fmt: skip
)
def test_with_the_firmwares_work_never_slow_and_its_frames_on_the_bus_nothing_is_the_firmwares(
    bench_misses: list[tuple[int, str, str]], effects: list[tuple[int, tuple[str, str], str]]
) -> None:
    """Whatever the bench's processes miss, and whatever frames come late at their receivers,
    the firmware is blamed for nothing while its own steps were fast and it sent every frame
    on time: the evidence for the firmware's side is its own work or its own silence."""
    events: dict[str, list[dict[str, Any]]] = {}
    for k, node, cause in bench_misses:
        kind = cause if cause in ("waited", "skipped") else "overrun"
        events.setdefault(node, []).append(
            ev(k, kind, late_ms=5.0, waited_ms=4.0, cause=cause, periods=12)
        )
    phase = {"plant": 0.0, "firmware": 0.3, "host": -0.3}  # in periods: each node's deadlines
    for k, (at, frame), what in effects:
        events.setdefault(at, []).append(ev(k + phase[at], what, frame=frame))
    a = run(events)
    assert all(f.side in SIDES for f in a.frames)
    assert not [f for f in a.frames if f.side == FIRMWARE]
    assert all(c.side == BENCH for c in a.misses)


def _grant(policy: str, priority: int, *, refused: tuple[str, ...] = ()) -> dict[str, Any]:
    rt = policy == "SCHED_FIFO"
    return {
        "asked": "fifo",
        "policy": policy,
        "priority": priority if rt else 0,
        "nice": 0,
        "memory_locked": rt,
        "cpus": [0, 1],
        "refused": list(refused),
        "watchdog_s": [0.5, 2.0] if rt else None,
        "real_time": rt,
    }


def test_the_scheduling_note_names_who_got_what_in_one_line() -> None:
    good = scheduling_note(
        {"log": {"sched": _grant("SCHED_FIFO", 9)}, "plant": {"sched": _grant("SCHED_FIFO", 10)},
         "host": {"sched": _grant("SCHED_FIFO", 10)}},
        {"sched": _grant("SCHED_FIFO", 11)},
    )  # fmt: skip
    assert good["note"] == (
        "SCHED_FIFO priority 11 (bus-server), priority 10 (plant, host), priority 9 (log); "
        "memory locked; cpus 0-1; watchdog 0.5/2 s"
    )
    assert good["real_time"] is True and good["complete"] is True


def test_a_run_without_privileges_says_not_real_time_and_each_refusal_once() -> None:
    why = ("SCHED_FIFO priority 10: Operation not permitted", "nice -10: Permission denied")
    relay = ("SCHED_FIFO priority 11: Operation not permitted", "nice -10: Permission denied")
    bad = scheduling_note(
        {"plant": {"sched": _grant("SCHED_OTHER", 0, refused=why)},
         "host": {"sched": _grant("SCHED_OTHER", 0, refused=why)}},
        {"sched": _grant("SCHED_OTHER", 0, refused=relay)},
    )  # fmt: skip
    assert bad["note"] == (
        "NOT real time: SCHED_OTHER nice 0 (plant, host, bus-server); memory not locked; "
        "cpus 0-1; refused: SCHED_FIFO: Operation not permitted; nice -10: Permission denied"
    )
    assert bad["real_time"] is False and bad["complete"] is False


@pytest.mark.parametrize("trigger", ["timer", "frame"])
def test_an_on_time_trace_has_no_late_send_whatever_the_trigger(trigger: str) -> None:
    records = trace()
    if trigger == "frame":  # the command right after its feedback
        records = [
            Record(r.t_s - (TIMER_PHASE_S - 0.0002), r.can_id, r.data)
            if r.can_id == dbc.VALVE_COMMAND_ID
            else r
            for r in records
        ]
    assert late_sends(sorted(records), trigger) == []


def test_the_sides_misses_are_given_as_merged_spans() -> None:
    a = run(
        {
            "plant": [
                ev(50, "overrun", late_ms=6.0, waited_ms=5.5, cause="not_scheduled"),
                ev(55, "overrun", late_ms=3.0, waited_ms=3.0, cause="not_scheduled"),
                ev(150, "overrun", late_ms=3.0, waited_ms=3.0, cause="not_scheduled"),
            ],
            "firmware": [ev(100 + 0.33, "slow_step", cpu_ms=4.0)],
        }
    )
    assert a.timing()["bench_missed_s"] == [[0.5, 0.553], [1.5, 1.503]]
    assert a.timing()["firmware_missed_s"] == []  # a slow step that made no frame late


def test_a_frame_late_on_the_bus_but_in_time_for_its_receiver_disturbs_nothing() -> None:
    a = run(
        {"host": [ev(10 - 0.3, "overrun", late_ms=2.5, waited_ms=0.0, cause="machine")]},
        trace(shift={(dbc.SETPOINT_ID, 10): 0.0025}),
    )
    assert [f.what for f in a.frames] == ["late_send 2.5 ms"]
    assert a.timing()["bench_missed_s"] != [] and a.timing()["bench_disturbed_s"] == []


def test_a_period_catching_up_takes_the_side_of_the_overrun_it_follows() -> None:
    a = run(
        {
            "firmware": [
                ev(30 + 0.3, "overrun", late_ms=25.0, cause="own_work"),
                ev(31 + 0.3, "overrun", late_ms=15.0, cause="catching_up"),
                ev(60 + 0.3, "overrun", late_ms=25.0, waited_ms=24.0, cause="not_scheduled"),
                ev(61 + 0.3, "overrun", late_ms=15.0, cause="catching_up"),
            ]
        }
    )
    assert [c.side for c in a.misses] == [FIRMWARE, FIRMWARE, BENCH, BENCH]


def test_a_command_not_sent_because_the_firmware_process_was_held_mid_step_is_the_benches() -> None:
    a = run(
        {
            "firmware": [ev(120 + 0.3, "stalled", wall_ms=9.0, cpu_ms=0.2)],
            "plant": [ev(121, "missing", frame="VALVE_COMMAND")],
        },
        trace(drop={(dbc.VALVE_COMMAND_ID, 120)}),
    )
    (f,) = a.frames
    assert f.side == BENCH and "held 9.0 ms in the middle of its work" in f.cause


def test_a_miss_the_hypervisor_explains_names_the_vm_host_and_its_steal() -> None:
    a = run(
        {
            "host": [
                ev(40, "overrun", late_ms=12.0, waited_ms=11.5, cause="hypervisor",
                   steal_ms=20.0, window_ms=21.0, preempted=0, faults=[0, 0])
            ]
        }
    )  # fmt: skip
    (c,) = a.misses
    assert (c.node, c.kind, c.side) == ("host", "hypervisor", BENCH)  # the bench could not hold
    text = a.per_node("host")["first_miss"]
    assert "the VM's host took the CPU" in text and "steal 20 ms over 21 ms" in text
    assert "not preempted" in text


def test_a_wait_with_no_steal_and_no_preemption_says_so() -> None:
    a = run(
        {
            "plant": [
                ev(40, "overrun", late_ms=12.0, waited_ms=12.1, cause="not_scheduled",
                   steal_ms=0.0, window_ms=19.0, preempted=0, faults=[2, 0])
            ]
        }
    )  # fmt: skip
    text = a.misses[0].text()
    assert text.startswith("the plant process not scheduled 12.0 ms (steal 0 ms over 19 ms")
    assert "not preempted" in text and "page faults 2 minor, 0 major" in text


def test_the_verdicts_reason_names_the_first_misss_cause() -> None:
    from host.analysis.expect import bench_misses

    m = {
        "clock": "realtime",
        "processes": True,
        "timing": {
            "host": {
                "overruns": 1,
                "first_miss": "the host process late 12.0 ms: the VM's host took the CPU "
                "(steal 20 ms over 21 ms) at 0.40 s",
            }
        },
    }
    bench, firmware = bench_misses(m)
    assert firmware == []
    assert bench == [
        "1 deadline(s) of the host process (first: the host process late 12.0 ms: the VM's "
        "host took the CPU (steal 20 ms over 21 ms) at 0.40 s)"
    ]
