"""What a node asks the OS for (host/nodes/sched.py): granted, refused and said in one line;
the watchdog that ends a runaway real-time loop; the collector kept out of the ticks.

The grants are asked in child processes: a test never changes the scheduling of the pytest
process itself.  Where a test needs what this machine may not grant (root's SCHED_FIFO, a
way to drop it), it skips saying which.
"""

from __future__ import annotations

import gc
import json
import os
import shutil
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from host.nodes.sched import (
    QuietCollector,
    RunQueue,
    SchedRequest,
    format_cpus,
    parse_cpus,
)

ASK = """
import json, sys, time
from host.nodes.sched import SchedRequest, request
req = SchedRequest(*json.loads(sys.argv[1]))
g = request(req)
print(json.dumps(g.to_json()))
"""


def _ask(policy: str, *, prefix: tuple[str, ...] = (), priority: int = 10) -> dict:
    r = subprocess.run(
        [*prefix, sys.executable, "-c", ASK, json.dumps([policy, priority])],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _fifo_granted_here() -> bool:
    try:
        return subprocess.run(["chrt", "-f", "10", "true"], capture_output=True).returncode == 0
    except OSError:
        return False


needs_fifo = pytest.mark.skipif(
    not _fifo_granted_here(), reason="this machine does not grant SCHED_FIFO here (chrt -f 10)"
)


def _drop_privileges() -> tuple[str, ...] | None:
    """A command prefix that runs its command without CAP_SYS_NICE and CAP_IPC_LOCK."""
    if os.geteuid() != 0:
        return ()  # already without them, unless an rtprio limit grants them (checked below)
    if shutil.which("capsh"):
        return ("capsh", "--drop=cap_sys_nice,cap_ipc_lock", "--", "-c", '"$0" "$@"')
    return None


@pytest.mark.slow
@needs_fifo
def test_a_node_gets_sched_fifo_where_the_os_grants_it_and_says_so_in_one_line() -> None:
    g = _ask("fifo")
    assert g["policy"] == "SCHED_FIFO" and g["priority"] == 10 and g["real_time"] is True
    assert g["refused"] == [] and g["watchdog_s"] == [0.5, 2.0]
    assert g["note"].startswith("SCHED_FIFO priority 10") and "\n" not in g["note"]


@pytest.mark.slow
def test_without_privileges_the_grant_falls_back_and_names_every_refusal() -> None:
    prefix = _drop_privileges()
    if prefix is None:
        pytest.skip("no way to drop CAP_SYS_NICE here (capsh missing)")
    g = _ask("fifo", prefix=prefix)
    if g["real_time"]:
        pytest.skip(f"this user is granted real time without privileges: {g['note']}")
    assert g["policy"] == "SCHED_OTHER" and g["watchdog_s"] is None
    refused = " | ".join(g["refused"])
    assert "SCHED_FIFO priority 10" in refused and "nice -10" in refused
    assert g["note"].startswith("SCHED_OTHER nice ")
    assert "SCHED_FIFO priority 10: " in g["note"].split("refused: ", 1)[1]


@pytest.mark.slow
def test_off_asks_for_nothing_and_says_so() -> None:
    g = _ask("off")
    assert g["asked"] == "off" and g["refused"] == [] and g["watchdog_s"] is None
    assert g["note"].endswith("(nothing asked: --sched off)")


RUNAWAY = """
import sys, time
from host.nodes.sched import SchedRequest, request
stopped = []
g = request(SchedRequest("fifo", 10, watchdog_s=(0.05, 1.0)), on_watchdog=lambda: stopped.append(1))
assert g.real_time, g.note()
t0 = time.process_time()
while not stopped and time.process_time() - t0 < 5.0:
    pass  # a loop that never blocks
print(f"stopped={bool(stopped)} policy={g.policy} cpu={time.process_time() - t0:.3f}")
"""


@pytest.mark.slow
@pytest.mark.realtime
@needs_fifo
def test_a_real_time_loop_that_never_blocks_is_demoted_and_stopped_by_its_watchdog() -> None:
    r = subprocess.run([sys.executable, "-c", RUNAWAY], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = dict(kv.split("=") for kv in r.stdout.split())
    assert out["stopped"] == "True" and out["policy"] == "SCHED_OTHER"
    # the soft limit is CPU time without blocking: it fired near 0.05 s, not the 5 s bound
    assert float(out["cpu"]) < 1.0
    assert "the real-time watchdog fired" in r.stderr


def test_a_request_outside_its_ranges_is_refused() -> None:
    for bad in (
        {"policy": "deadline"},
        {"priority": 0},
        {"priority": 100},
        {"nice": -21},
        {"cpus": frozenset()},
    ):
        with pytest.raises(ValueError):
            SchedRequest(**bad)  # type: ignore[arg-type]


def test_the_relay_asks_one_priority_above_the_nodes() -> None:
    assert SchedRequest(priority=10).above().priority == 11
    assert SchedRequest(priority=99).above().priority == 99
    assert SchedRequest("rr", 20, cpus=frozenset({1})).args() == [
        "--sched", "rr", "--rt-priority", "20", "--cpus", "1",
    ]  # fmt: skip


@given(st.frozensets(st.integers(0, 127), min_size=1))
def test_cpu_lists_round_trip_through_the_kernels_format(cpus: frozenset[int]) -> None:
    assert parse_cpus(format_cpus(cpus)) == cpus


@pytest.mark.parametrize("text", ["", "a", "1-", "-1", "1,,2", "0-x"])
def test_a_bad_cpu_list_is_refused(text: str) -> None:
    with pytest.raises(ValueError, match="CPU list"):
        parse_cpus(text)


def test_the_quiet_collector_freezes_start_up_and_collects_only_when_asked() -> None:
    was_enabled = gc.isenabled()
    c = QuietCollector()
    try:
        c.start()
        # frozen objects that die later leave the permanent generation (another thread of
        # a pytest-xdist worker frees some): the count only falls from what start froze
        assert not gc.isenabled() and c.frozen > 0 and 0 < gc.get_freeze_count() <= c.frozen
        junk = [[i] for i in range(3 * c.thresholds[0])]  # more than generation 0's threshold
        assert c.due() is not None and gc.get_count()[0] >= c.thresholds[0]
        cost = c.idle()
        del junk
        assert cost > 0 and sum(c.collections) == 1 and c.due() is None
        assert c.figures()["cost_ms"]["n"] == 1
    finally:
        c.stop()
        gc.unfreeze()
        if was_enabled:
            gc.enable()
    assert gc.isenabled() == was_enabled


@pytest.mark.skipif(not os.path.exists(RunQueue.PATH), reason="needs Linux schedstat")
def test_the_run_queue_reading_grows_with_cpu_time() -> None:
    rq = RunQueue()
    try:
        first = rq.read()
        assert first is not None
        t = os.times()[0]
        while os.times()[0] - t < 0.05:  # 50 ms of CPU
            pass
        second = rq.read()
        assert second is not None
        assert second[0] - first[0] >= 0.04  # on a CPU: at least the spin
        assert second[1] >= first[1] >= 0.0  # waiting: never goes back
    finally:
        rq.close()
    assert rq.read() is None


# -- what else happened over a missed period ---------------------------------------------

STAT = """cpu  100 0 50 900 0 0 0 {total} 0 0
cpu0 50 0 25 450 0 0 0 {c0} 0 0
cpu1 50 0 25 450 0 0 0 {c1} 0 0
intr 12345 0 0
"""


def test_the_miss_context_gives_each_cpus_steal_and_the_threads_switches_since_its_mark(
    tmp_path,  # noqa: ANN001
) -> None:
    from host.nodes.sched import MissContext

    stat = tmp_path / "stat"
    stat.write_text(STAT.format(total=10, c0=4, c1=6))
    usage = iter([(5, 100, 0), (8, 103, 1)])
    t = iter([1.0, 1.025])
    ctx = MissContext(
        stat_path=str(stat), usage=lambda: next(usage), cpu=lambda: 1, mono=lambda: next(t),
        tick_s=0.01,
    )  # fmt: skip
    assert ctx.since() is None  # nothing before the first mark
    ctx.mark()
    stat.write_text(STAT.format(total=13, c0=4, c1=9))
    f = ctx.since()
    ctx.close()
    assert f is not None
    assert f.steal_by_cpu_s == pytest.approx((0.0, 0.03)) and f.steal_s == pytest.approx(0.03)
    assert f.steal_at_least_s == pytest.approx(0.02)  # whole ticks: one less is certain
    assert (f.preempted, f.faults, f.cpu) == (3, (3, 1), 1)
    assert f.window_s == pytest.approx(0.025)
    assert f.fields()["steal_ms_by_cpu"] == [0.0, 30.0] and f.fields()["window_ms"] == 25.0


def test_the_miss_context_without_proc_stat_gives_no_steal_rather_than_zero() -> None:
    from host.nodes.sched import MissContext

    ctx = MissContext(stat_path="/nonexistent/stat", usage=lambda: None, cpu=lambda: None)
    ctx.mark()
    f = ctx.since()
    assert f is not None and f.steal_s is None and f.preempted is None and f.faults is None
    assert f.steal_at_least_s == 0.0


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="needs Linux /proc/stat")
def test_the_miss_context_reads_this_machines_counters() -> None:
    from host.nodes.sched import MissContext

    ctx = MissContext()
    ctx.mark()
    f = ctx.since()
    ctx.close()
    assert f is not None and len(f.steal_by_cpu_s) == os.cpu_count()  # every CPU's line
    assert f is not None and f.steal_s is not None and f.steal_s >= 0.0
    assert f.preempted is not None and f.preempted >= 0


def test_the_kernels_preemption_is_read_from_debugfs_then_the_command_line_then_the_build(
    tmp_path,  # noqa: ANN001
) -> None:
    from host.nodes.sched import kernel_preemption

    debugfs, cmdline = tmp_path / "preempt", tmp_path / "cmdline"
    debugfs.write_text("none voluntary (full) lazy\n")
    cmdline.write_text("console=ttyS0 preempt=none quiet -- --init preempt=full\n")
    assert kernel_preemption(debugfs=str(debugfs), cmdline=str(cmdline)) == "full"
    missing = str(tmp_path / "missing")
    assert kernel_preemption(debugfs=missing, cmdline=str(cmdline)) == "none"
    cmdline.write_text("console=ttyS0 quiet -- preempt=none\n")  # after --: init's
    no_word = {"debugfs": missing, "cmdline": str(cmdline)}
    assert kernel_preemption(**no_word, version="#1 SMP PREEMPT_RT Tue") == "rt"
    assert kernel_preemption(**no_word, version="#1 SMP PREEMPT Tue") == "full"
    assert kernel_preemption(**no_word, version="#1 SMP PREEMPT_DYNAMIC Tue") is None
    assert kernel_preemption(**no_word, version="#1 SMP Tue") is None


TEARDOWN = """
import os, sys
import host.nodes.cli as node_cli
from host.commands.cli import main
shutdown = node_cli._shutdown
def _shutdown(bus):
    print("teardown policy", os.sched_getscheduler(0), file=sys.stderr)
    shutdown(bus)
node_cli._shutdown = _shutdown
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
@needs_fifo
def test_a_node_gives_up_real_time_before_its_teardown(tmp_path) -> None:
    """Every ``run --processes`` on an idle 2-core machine missed one host deadline (10-13
    ms, 6 runs of 6) in the scenario's last period: the plant and the firmware, which stop
    there by themselves, tore down at the nodes' SCHED_FIFO priority.  Now the teardown
    runs at SCHED_OTHER, after the loop ran at SCHED_FIFO."""
    argv = ["log", str(tmp_path / "t.blf"), "-i", "virtual", "-c", "teardown", "--duration",
            "0.2", "--sched", "fifo"]  # fmt: skip
    r = subprocess.run(
        [sys.executable, "-c", TEARDOWN, *argv], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert "scheduling: SCHED_FIFO priority" in r.stderr, r.stderr
    assert f"teardown policy {os.SCHED_OTHER}" in r.stderr, r.stderr
