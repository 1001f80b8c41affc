"""E2E protection: CRC, alive counter, length, and frames a classic CAN node never sees.

docs/firmware.md, "E2E and validation".  Each fault acts on what the firmware receives
(its connection on the bench's bus) from 2.5 s on, on PLANT_FEEDBACK (0x100) or SETPOINT
(0x120).  A refused frame shows on the bus twice: CONTROLLER_STATUS.RejectedFrames counts
it, and with nothing but refused frames the node behaves as if its input were silent and
enters SAFE.  How fast it does is FW-SAFE-01's and FW-SAFE-02's requirement; here SAFE
must only come (within :data:`AS_IF_SILENT_S`), so that a firmware whose timeout is wrong
fails those requirements and not these.
"""

from __future__ import annotations

import pytest

from host.base.errors import BenchError
from host.benchtest.session import BenchSession

PERIOD_S = 0.01
AS_IF_SILENT_S = 0.5
"""SAFE within this of the first refused frame: the node took none of them."""
WINDOW_S = 0.3
"""Each fault's window: 30 frames of its message in lock-step.  In real time the firmware
is given as many as the periods it read in, so the checks count what the bench's fault did
(:meth:`~host.benchtest.session.BenchSession.fault_did`), never the window's arithmetic."""


def given(bench: BenchSession, fault: str, what: str) -> int:
    """Frames ``fault`` gave the firmware (see :data:`WINDOW_S`); a bench whose fault gave
    none has tested nothing: that is the bench's error, not the device's failure."""
    n = bench.fault_did(fault, what)
    if n == 0:
        raise BenchError(f"the {fault} fault gave the firmware no frame: nothing was tested")
    return n


def rejected_since(bench: BenchSession, t_s: float) -> float:
    """How much CONTROLLER_STATUS.RejectedFrames rose from ``t_s`` to now (it saturates at 255)."""
    got = bench.samples("RejectedFrames", t_s)
    return got.values[-1] - got.values[0] if got.values else 0.0


@pytest.mark.requirement("FW-E2E-01")
@pytest.mark.faults("bad-crc:ids=0x100,from=2.5,to=2.8")
def test_feedback_with_a_bad_crc_is_refused(running: BenchSession) -> None:
    running.run_to(2.5)
    running.expect("NodeState", "==", "SAFE", within=AS_IF_SILENT_S)
    running.run_to(2.5 + WINDOW_S + PERIOD_S)
    running.expect_value(
        "every bad-CRC frame counted in RejectedFrames", rejected_since(running, 2.49), ">=",
        given(running, "bad-crc", "corrupted"), signals=("RejectedFrames",), window=(2.4, 2.9),
    )  # fmt: skip


@pytest.mark.requirement("FW-E2E-01")
@pytest.mark.faults("bad-crc:ids=0x120,from=2.5,to=2.8")
def test_setpoint_with_a_bad_crc_is_refused(running: BenchSession) -> None:
    running.run_to(2.5)
    running.expect("NodeState", "==", "SAFE", within=AS_IF_SILENT_S)


@pytest.mark.requirement("FW-E2E-02")
@pytest.mark.faults("freeze-counter:ids=0x100,from=2.5,to=2.8")
def test_a_frozen_alive_counter_is_refused(running: BenchSession) -> None:
    running.run_to(2.5)  # the first frozen frame carries its true counter; none after it is used
    running.expect("NodeState", "==", "SAFE", within=AS_IF_SILENT_S)
    running.expect_value(
        "frozen frames counted in RejectedFrames", rejected_since(running, 2.49), ">=", 2,
        signals=("RejectedFrames",), window=(2.4, 2.6),
    )  # fmt: skip


@pytest.mark.requirement("FW-E2E-03")
@pytest.mark.faults("skip-counter:step=2,ids=0x100,from=2.5,to=2.6")
def test_an_alive_counter_ahead_of_time_is_refused(running: BenchSession) -> None:
    # the first frame is on time, the nine after it two counts a period ahead (within 14
    # periods no multiple of 2 lands on the elapsed count); a firmware whose feedback
    # timeout is longer than that would see the counter wrap into doubt (docs/firmware.md)
    running.run_to(2.6 + 2 * PERIOD_S)
    running.expect_value(
        "every frame ahead of time counted in RejectedFrames", rejected_since(running, 2.49),
        ">=", given(running, "skip-counter", "skipped") - 1,  # the first is on time
        signals=("RejectedFrames",), window=(2.4, 2.7),
    )  # fmt: skip


@pytest.mark.requirement("FW-E2E-03")
@pytest.mark.faults("drop:p=1,ids=0x100,from=2.5,to=2.52")
def test_a_counter_that_skipped_lost_frames_is_accepted(running: BenchSession) -> None:
    before = running.latest("RejectedFrames")
    running.run_to(2.5)  # two frames lost: the third's counter is two ahead, as time is
    running.expect_always("NodeState", "==", "RUN", for_s=0.5)
    running.expect_always("RejectedFrames", "==", before, for_s=0.1, name="nothing refused")


@pytest.mark.requirement("FW-E2E-04")
@pytest.mark.faults(
    "silent:node=plant,from=2.5,to=2.8",
    "malformed:kind=length,rate=1,ids=0x100,from=2.5,to=2.8",
)
def test_feedback_of_the_wrong_length_is_refused(running: BenchSession) -> None:
    running.run_to(2.5)  # only wrong-length feedback comes from here on
    running.expect("NodeState", "==", "SAFE", within=AS_IF_SILENT_S)
    running.run_to(2.5 + WINDOW_S + PERIOD_S)
    running.expect_value(
        "every wrong-length frame counted in RejectedFrames", rejected_since(running, 2.49),
        ">=", given(running, "malformed", "injected"), signals=("RejectedFrames",),
        window=(2.4, 2.9),
    )  # fmt: skip


@pytest.mark.requirement("FW-E2E-05")
@pytest.mark.parametrize(
    "bench_faults",
    [
        f"malformed:kind={kind},rate=3,ids=0x100/0x120,from=2.5,to=3.5"
        for kind in ("extended", "fd")
    ],
    ids=["extended", "fd"],
)
def test_extended_and_fd_frames_never_reach_the_checks(running: BenchSession) -> None:
    running.run_to(2.5)  # three frames a period with the feedback's and setpoint's ids
    before = running.latest("RejectedFrames")
    running.expect_always("NodeState", "==", "RUN", for_s=1.0)
    running.expect_always("RejectedFrames", "==", before, for_s=0.01, name="nothing refused")
    running.expect_band("RodPosition", 0.098, 0.102, for_s=0.2)
