"""The alive-counter rule against frames that arrive late, in order and complete.

A sender sends one frame per period; frame ``k`` leaves in period ``k`` and the
receiver takes it in period ``k + L`` (its lateness ``L``), frames never
overtaking each other.  The rule is meant to use a frame when it is at most
one period late and to refuse it when it is older.  A separate-process run
on the wall clock showed the rule refusing every frame of an on-time stream
after one that had come a period late: the reference's own lateness was
forgotten, so the next on-time frame looked ahead of time and so did every
frame after it, until the feedback timed out and the firmware went to SAFE
(trace of the run: periods with 1, 0, 1, 2, 1, 1, ... frames, nothing lost).
"""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

import dbc
from dbc import e2e as dbc_e2e
from firmware_model import codec
from firmware_model import e2e as fw_e2e
from tests.helpers.hyp import light

DATA_ID = codec.PLANT_FEEDBACK_FRAME_ID
LENGTH = codec.PLANT_FEEDBACK_LENGTH


def _frame(k: int) -> bytes:
    data = bytearray(LENGTH)
    data[2] = k & 0xFF  # a payload that changes with every frame
    dbc_e2e.protect(DATA_ID, data, k)
    return bytes(data)


def _periods(lateness: list[int]) -> list[list[int]]:
    """The frame numbers taken in each period, frame k arriving in period k + lateness[k]."""
    arrival = [k + late for k, late in enumerate(lateness)]
    assert arrival == sorted(arrival), "frames arrive in order"
    periods: list[list[int]] = [[] for _ in range(max(arrival) + 1)]
    for k, p in enumerate(arrival):
        periods[p].append(k)
    return periods


def _run(receiver, periods: list[list[int]]) -> tuple[list[int], int]:
    """Feed the periods: the frame numbers accepted, and how many frames were refused."""
    used: list[int] = []
    refused = 0
    for ks in periods:
        accepted, why = receiver.period([_frame(k) for k in ks])
        used += [accepted_k for accepted_k in ks if _frame(accepted_k) in accepted]
        refused += len(why)
    return used, refused


RECEIVERS = {
    "dbc": lambda: dbc_e2e.Receiver(DATA_ID, LENGTH),
    "firmware": lambda: fw_e2e.Receiver(DATA_ID, LENGTH),
}


@pytest.mark.parametrize("make", RECEIVERS.values(), ids=RECEIVERS.keys())
def test_the_recorded_run_refuses_nothing(make) -> None:
    # frame 3 comes a period late, frame 4 too, then frame 5 on time beside it
    lateness = [0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0]
    periods = _periods(lateness)
    assert [len(p) for p in periods] == [1, 1, 1, 0, 1, 2, 1, 1, 1, 1, 1, 1]
    used, refused = _run(make(), periods)
    assert refused == 0 and used == list(range(len(lateness)))


def _in_order(max_late: int):
    """Lateness of each frame (the first on time), frames never overtaking one another."""

    @st.composite
    def build(draw) -> list[int]:
        steps = draw(st.lists(st.integers(-max_late, max_late), min_size=1, max_size=80))
        lateness = [0]
        for step in steps:
            # frame k+1 may not arrive before frame k: lateness drops by at most one
            lateness.append(min(max_late, max(0, lateness[-1] + step, lateness[-1] - 1)))
        return lateness

    return build()


@pytest.mark.parametrize("make", RECEIVERS.values(), ids=RECEIVERS.keys())
@given(lateness=_in_order(1))
@light
def test_frames_at_most_one_period_late_are_all_used(make, lateness: list[int]) -> None:
    used, refused = _run(make(), _periods(lateness))
    assert refused == 0 and used == list(range(len(lateness)))


@pytest.mark.parametrize("make", RECEIVERS.values(), ids=RECEIVERS.keys())
@given(lateness=_in_order(4))
@light
def test_a_frame_is_used_exactly_when_it_is_at_most_one_period_late(
    make, lateness: list[int]
) -> None:
    # the receiver never times out here (that is the node's rule, not the receiver's), so
    # a 4-bit counter more than MAX_DELTA_COUNTER counts past the last frame used is in doubt
    expected = [0]  # the first frame after power-on is on time
    for k, late in enumerate(lateness[1:], start=1):
        if late <= 1 and k - expected[-1] <= dbc_e2e.MAX_DELTA_COUNTER:
            expected.append(k)
    used, _ = _run(make(), _periods(lateness))
    assert used == expected


@pytest.mark.parametrize("make", RECEIVERS.values(), ids=RECEIVERS.keys())
def test_a_node_that_takes_two_frames_in_its_first_period_holds_the_stream_on_time(make) -> None:
    # seen at the plant of a run of separate processes: it started a period before the
    # firmware's first command, took commands 1 and 2 together, and from then on refused
    # every command that came a period late (taken as two periods late)
    periods = [[], [1, 2], [3], [4], [], [5, 6], [7], [], [8, 9], [10]]
    used, refused = _run(make(), periods)
    assert refused == 0 and used == list(range(1, 11))


@pytest.mark.parametrize("make", RECEIVERS.values(), ids=RECEIVERS.keys())
def test_the_first_period_takes_its_frames_in_sequence_up_to_the_bound(make) -> None:
    # four queued before the node's first period: the newest three kept (the C's buffer), the
    # oldest refused, and the stream goes on from the newest
    used, refused = _run(make(), [[0, 1, 2, 3], [4], [5]])
    assert used == [1, 2, 3, 4, 5] and refused == 1


# ---------------------------------------------------------------------- many frames at once
@given(
    st.sampled_from(dbc.PERIODIC_IDS),
    st.lists(st.tuples(st.binary(min_size=7, max_size=7), st.booleans()), max_size=40),
)
def test_checking_many_frames_at_once_decides_as_frame_by_frame(frame_id, items) -> None:
    """A trace's analysis checks each id's frames as one array: the same verdicts as check()."""
    data_id = dbc.e2e_data_id(frame_id)
    frames = []
    for payload, protected in items:
        data = bytearray(b"\x00" + payload)
        if protected:
            dbc_e2e.protect(data_id, data, data[1] & 0x0F)
        frames.append(bytes(data))
    got = dbc_e2e.check_many(data_id, frames)
    assert got.tolist() == [dbc_e2e.check(data_id, f) for f in frames]
    assert all(got[i] for i, (_, protected) in enumerate(items) if protected)
