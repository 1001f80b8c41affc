"""The bench on a kernel SocketCAN bus, vcan0: the socketcan tier (``pytest -m socketcan``).

Every test here needs a kernel with vcan and ``vcan0`` up; elsewhere they skip with one
reason (tests/conftest.py).  `.ci/run` runs them inside a throwaway VM
(``.ci/vm/boot``: User-mode Linux over the host's filesystem) that creates vcan0, and
takes the tier's JUnit XML and exit status back out.  On a Linux machine with vcan
(docs/socketcan.md) ``pytest -m socketcan`` runs them directly.

Real time in the VM: its processes make system calls through the UML kernel (each a
round trip through ptrace), several times dearer than on the host, and the 2-core host is
shared.  Four node processes did not keep the 10 ms grid there (period error p50 20 ms),
so the real-time tests run every node on a slower clock, ``--time-scale``
:data:`TIME_SCALE` (``PNEUBENCH_TIME_SCALE``, set by `.ci/run`; 1, real time, by default
on a real machine): each 10 ms period lasts that many times as long on the wall clock,
the metrics stay in scenario time.  ``benchmarks/socketcan_vm.py`` measures what the VM
costs against the host.

Waits are on events (a ``ready`` line, a process's exit, a line of candump's) and bounded
by :data:`HANG_S`, which only a hang reaches: starting a node in the VM takes tens of
seconds on a loaded machine.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import time
from collections import Counter
from pathlib import Path

import can
import pytest

import dbc
from dbc.codec import codec
from host.analysis.trace import Record, read
from host.analysis.verdict import Verdict, exit_status
from host.bench.lockstep import BenchOptions, private_bus, run
from host.commands.cli import main
from host.interfaces.canbus import RECORDER_QUEUE_BYTES, acceptance_filters
from host.nodes import NodeLoop
from host.nodes.log import LogProgram
from host.nodes.realtime import GridClock
from host.scenarios.scenario import load
from tests.conftest import VCAN
from tests.helpers.procutil import Procs, cli

pytestmark = [pytest.mark.socketcan, pytest.mark.slow]

TIME_SCALE = float(os.environ.get("PNEUBENCH_TIME_SCALE", "1"))
"""``--time-scale`` of the real-time tests: wall seconds per second of scenario time."""
HANG_S = 900.0
STARTUP_LEAD_S = 5.0
"""``--startup-s`` of a process run, times ``--time-scale``: scenario time 0 this long after
the last node said 'ready' (every node imports python-can, cantools and numpy through the
VM's kernel first; the runner waits for that up to 90 s plus this lead).  A run whose
nodes were not ready by then skips, saying so: the machine was too slow, not the bench
wrong.  ``PNEUBENCH_STARTUP_S`` overrides it."""


def startup_s() -> float:
    if "PNEUBENCH_STARTUP_S" in os.environ:
        return float(os.environ["PNEUBENCH_STARTUP_S"])
    return STARTUP_LEAD_S * TIME_SCALE


BUS = ["-i", "socketcan", "-c", VCAN]
SOCKETCAN = {"interface": "socketcan", "channel": VCAN}


def can_utils(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"can-utils missing ({', '.join(missing)}): apt-get install can-utils")


def can_util(*argv: str) -> None:
    """Run a can-utils command to its end (cansend, cangen -n N)."""
    subprocess.run(argv, check=True, timeout=HANG_S, capture_output=True)


def metrics_of(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def _frames(records: list[Record]) -> list[tuple[int, bytes]]:
    return [(r.can_id, r.data) for r in records]


def time_not_kept(figures: dict[str, tuple[float | None, float]]) -> str | None:
    """Why the nodes did not keep their grid, measured (None: they kept it).

    ``figures``: label -> (a p99 in wall ms, its bound).  A run that did not keep time
    says nothing about the bench, only about the machine: its test skips with these.
    """
    late = [f"{k} {v} ms > {lim:g} ms" for k, (v, lim) in figures.items() if v is None or v > lim]
    if not late:
        return None
    return (
        f"the machine did not keep the {dbc.PERIOD_S * TIME_SCALE * 1e3:g} ms grid "
        f"(--time-scale {TIME_SCALE:g}, load {os.getloadavg()[0]:.1f}): " + "; ".join(late)
    )


def scenario_timing(m: dict) -> dict[str, tuple[float | None, float]]:
    """A process run's timing within the scenario (not its start-up): the firmware's own
    period error p99 (its CONTROLLER_TIMING frames, worst second) within a quarter period,
    the bus's PLANT_FEEDBACK-to-VALVE_COMMAND p99 (the trace) within half a period."""
    period_ms = dbc.PERIOD_S * TIME_SCALE * 1e3
    reply = m["timing"]["bus_reply_latency_ms"]
    return {
        "firmware period error p99": (
            m["timing"]["firmware_reported"].get("worst_PeriodErrorP99_ms"),
            period_ms / 4,
        ),
        "feedback-to-command p99": (reply["p99"] if reply else None, period_ms / 2),
    }


# -- lock-step on vcan0 -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def lockstep_pair(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """paper-tracking in lock-step on vcan0 and on the in-process bus, the same epoch."""
    sc = load("paper-tracking")
    out = {}
    for name, bus in (("vcan0", SOCKETCAN), ("inprocess", private_bus())):
        d = tmp_path_factory.mktemp(f"lockstep-{name}")
        r = run(BenchOptions(sc, d, bus_kwargs=bus, plots=False, epoch_s=0.0, plant="pure"))
        out[name] = {"metrics": r.metrics, "records": read(d / "trace.blf")}
    return out


def test_lockstep_on_vcan0_keeps_paper_tracking_within_2mm(lockstep_pair) -> None:
    m = lockstep_pair["vcan0"]["metrics"]
    assert m["tracking_within_2mm"] is True and m["clean"] is True, m["problems"]
    assert m["ticks_missing"] == lockstep_pair["inprocess"]["metrics"]["ticks_missing"]


def test_lockstep_on_vcan0_sends_the_in_process_runs_frames_byte_for_byte(lockstep_pair) -> None:
    kernel, own = lockstep_pair["vcan0"]["records"], lockstep_pair["inprocess"]["records"]
    assert len(kernel) == len(own) > 8000
    assert kernel == own  # identifier, data and (simulated) timestamp of every frame


# -- the nodes take the kernel's receive time and filter --------------------------------------


class _Arrivals(NodeLoop):
    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus, GridClock())
        self.arrivals: list[float] = []

    def on_frame(self, msg: can.Message, t: float) -> None:
        self.arrivals.append(t)


def test_a_frame_left_waiting_in_the_socket_keeps_the_kernels_arrival_time() -> None:
    with can.Bus(**SOCKETCAN) as tx, can.Bus(**SOCKETCAN) as rx:
        node = _Arrivals(rx)
        assert node.kernel_stamps is True
        tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        sent = node.clock.now()
        time.sleep(0.3)  # the frame waits in rx's socket, as behind a busy node's tick
        read_from = node.clock.now()
        node.receive_until(read_from + 0.05)
    (t,) = node.arrivals
    assert t <= sent and t < read_from - 0.25  # the kernel's stamp, not the read's


def test_an_acceptance_filter_is_the_kernels_and_passes_only_the_nodes_ids() -> None:
    with (
        can.Bus(**SOCKETCAN) as tx,
        can.Bus(**SOCKETCAN, can_filters=acceptance_filters("plant")) as rx,
    ):
        assert rx._is_filtered is True  # python-can installed it in the kernel
        for can_id in (0x7A0, dbc.PLANT_FEEDBACK_ID, dbc.VALVE_COMMAND_ID):
            tx.send(can.Message(arbitration_id=can_id, data=bytes(4), is_extended_id=False))
        got = []
        while (msg := rx.recv(timeout=0.5)) is not None:
            got.append(msg.arbitration_id)
    assert got == [dbc.VALVE_COMMAND_ID]


def test_the_loggers_queue_on_vcan0_holds_a_stall_and_what_the_kernel_dropped_is_counted(
    tmp_path: Path,
) -> None:
    with can.Bus(**SOCKETCAN) as tx, can.Bus(**SOCKETCAN) as rx:
        log = LogProgram(rx, tmp_path / "t.blf", end_t=time.time() + 10.0)
        rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
        assert log.stats()["receive_queue"]["bytes"] >= 2 * min(RECORDER_QUEUE_BYTES, rmem_max)
        # Linux's default queue, 212992 bytes, as the logger had before it asked for more
        rx.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 212992 // 2)
        for i in range(1000):  # while the logger is not scheduled: more than 278 frames
            tx.send(can.Message(arbitration_id=0x100, data=i.to_bytes(2, "little")))
        final = log.run()
    dropped = final["receive_queue"]["dropped"]
    assert dropped > 0 and final["frames"] + dropped == 1000
    assert len(read(tmp_path / "t.blf")) == final["frames"]


# -- every node its own process on vcan0, candump recording --------------------------------


@pytest.fixture(scope="module")
def process_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """``run --processes`` of paper-tracking on vcan0 (``--time-scale``), recorded by
    ``candump -L vcan0`` from before the first node starts to after the last stops."""
    can_utils("candump")
    tmp = tmp_path_factory.mktemp("processes")
    out = tmp / "run"
    startup = startup_s()
    procs = Procs()
    try:
        # line-buffered (its stdout is a pipe), a 1 MiB socket buffer: nothing lost to a stall
        candump = procs.start("candump", ["stdbuf", "-oL", "candump", "-L", "-r", "1048576", VCAN])
        # a marker, sent until candump shows it: it is listening then (a frame sent before
        # its socket is bound never reaches it)
        with can.Bus(**SOCKETCAN) as bus:
            deadline = time.monotonic() + HANG_S
            while True:
                bus.send(can.Message(arbitration_id=0x7FF, data=b"up", is_extended_id=False))
                try:
                    candump.wait_line(lambda ln: "7FF#" in ln, timeout=0.5)
                    break
                except AssertionError:
                    if time.monotonic() > deadline or candump.proc.poll() is not None:
                        raise
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            status = main(
                [
                    "run", "--processes", *BUS, "--time-scale", f"{TIME_SCALE:g}",
                    "--startup-s", f"{startup:g}", "--out", str(out), "--quiet", "--no-plots",
                ]
            )  # fmt: skip
        if status == 2 and "did not start within" in err.getvalue():
            pytest.skip(f"{err.getvalue().strip()} (load {os.getloadavg()[0]:.1f})")
        assert status in (0, 1, 3), err.getvalue()  # PASS, FAIL, or the bench missed
        assert candump.stop(signal.SIGINT, timeout=HANG_S) in (0, -signal.SIGINT)
        lines = [ln for ln in candump.lines if ln.strip() and "7FF#" not in ln]
    finally:
        procs.close()
    log = tmp / "candump.log"
    log.write_text("\n".join(lines) + "\n")
    return {"status": status, "out": out, "candump": log, "tmp": tmp}


def test_processes_on_vcan0_say_truthfully_how_the_run_went(process_run) -> None:
    m = metrics_of(process_run["out"])
    # the exit status is the verdict's; a PASS only of a clean run (a stall on a loaded machine
    # may have sent the firmware to SAFE: then not PASS, and the problems said)
    assert process_run["status"] == exit_status(Verdict.parse(m["verdict"])), m["problems"]
    assert m["processes"] is True and m["interrupted"] is False
    assert m["bus"] == SOCKETCAN and m["time_scale"] == TIME_SCALE
    assert m["verdict"] != "PASS" or m["clean"]


def test_processes_on_vcan0_keep_paper_tracking_within_2mm(process_run) -> None:
    m = metrics_of(process_run["out"])
    why = time_not_kept(scenario_timing(m))
    if why is not None:
        pytest.skip(why)
    assert m["tracking_within_2mm"] is True, (m["steps"], m["timing"])
    assert m["nodes"]["firmware"]["state"] == "RUN"


def test_every_node_on_vcan0_takes_the_kernels_receive_time_and_filter(process_run) -> None:
    nodes = metrics_of(process_run["out"])["nodes"]
    for name in ("plant", "firmware", "host"):
        assert nodes[name]["receive_stamps"] == "kernel", name
        assert nodes[name]["acceptance_filter"] == "kernel", name
        assert nodes[name]["bus_errors"] == 0 and nodes[name]["error_frames"] == {}, name
    # only its own identifiers reach a node: the firmware ignored no foreign frame
    assert nodes["firmware"]["ignored_frames"] == 0


def _logger_dropped(process_run: dict) -> int:
    """Frames the kernel dropped from the run's logger's receive queue (its figures)."""
    return int(metrics_of(process_run["out"])["nodes"]["log"]["receive_queue"]["dropped"])


def _subsequence(part: list[bytes], whole: list[bytes]) -> bool:
    rest = iter(whole)
    return all(any(d == w for w in rest) for d in part)


def test_candump_recorded_every_frame_the_bench_logger_recorded(process_run) -> None:
    theirs = _frames(read(process_run["candump"]))
    ours = _frames(read(process_run["out"] / "trace.blf"))
    dropped = _logger_dropped(process_run)
    log = metrics_of(process_run["out"])["nodes"]["log"]
    # a whole run's frames (8000 and more in a clean one; a run whose nodes fell silent for a
    # while in the VM had 7629), each the logger read written to the trace
    assert len(ours) == log["frames"] > 4000
    # the logger's deep queue holds a long stall; a longer one drops frames, counted by the
    # kernel: the trace is then short by exactly that count, and the run says so
    assert not Counter(ours) - Counter(theirs)
    assert (Counter(theirs) - Counter(ours)).total() == dropped
    if dropped:
        assert metrics_of(process_run["out"])["verdict"] != "PASS"
    for can_id in {i for i, _ in ours}:  # each identifier has one sender: its order is kept
        mine, candumps = ([d for i, d in f if i == can_id] for f in (ours, theirs))
        assert mine == candumps if not dropped else _subsequence(mine, candumps)


def test_report_of_the_candump_log_gives_the_runs_metrics(process_run, tmp_path) -> None:
    args = ["report", str(process_run["candump"]), "--out", str(tmp_path), "--quiet"]
    status = main([*args, "--time-scale", f"{TIME_SCALE:g}", "--no-plots"])
    assert status in (0, 1, 3)  # a verdict, not a broken report
    rep, ran = metrics_of(tmp_path), metrics_of(process_run["out"])
    # the log tells the run as it went: a clean run's passes, and a failed one (a stall in
    # the VM's tier once left nodes silent) is never called good from its log. A log alone
    # cannot tell the bench's misses from the firmware's: the run's INCONCLUSIVE may be the
    # report's PASS (every frame in time) or FAIL (what the bench's misses did)
    if ran["verdict"] == "PASS":
        assert status == 0, rep["problems"]
    elif ran["verdict"] == "FAIL":
        assert status != 0 and rep["verdict"] != "PASS", rep["problems"]
    assert rep["scenario"] == "paper-tracking" and rep["clock"] == "realtime"
    if dropped := _logger_dropped(process_run):
        # the run's trace lacks what its logger's queue dropped, candump's log has it: the
        # run is the bench's miss, and the log shows no tick without a frame the run had
        health = {c["name"]: c for c in ran["judgement"]["checks"]}["bench kept real time"]
        assert ran["verdict"] == "INCONCLUSIVE" and health["verdict"] == "INCONCLUSIVE"
        assert f"{dropped} frame(s) dropped by the log process" in health["detail"], health
        for kind, n in rep["ticks_missing"].items():
            assert n <= ran["ticks_missing"][kind], kind
        return
    for key in ("rise_time_s", "overshoot_pct", "settling_time_s", "within_2mm", "sim_time_s"):
        assert rep[key] == ran[key], key
    assert rep["ticks_missing"] == ran["ticks_missing"]
    assert rep["ise_m2s"] == pytest.approx(ran["ise_m2s"], rel=1e-3)


def test_report_of_a_slowed_log_without_its_time_scale_is_refused(process_run, capsys) -> None:
    if TIME_SCALE == 1:
        pytest.skip("the process run was in real time")
    args = ["report", str(process_run["candump"]), "--out", str(process_run["tmp"] / "r")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert f"--time-scale {TIME_SCALE:g}" in err and len(err.splitlines()) == 1


# -- node programs against vcan0, with can-utils traffic on the bus ---------------------------


def _stats(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _wait(predicate, what: str) -> None:  # noqa: ANN001
    end = time.monotonic() + HANG_S
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)  # polling for an event, not timing anything


def _frame(can_id: int, data: bytes) -> str:
    return f"{can_id:03X}#{data.hex().upper()}"


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """``pneubench log``, ``plant`` and ``firmware`` on vcan0 while can-utils put foreign and
    broken traffic on the bus, a bus-off error frame, the link down and up, then
    ``pneubench gains`` reads and changes the firmware's set over XCP."""
    can_utils("cansend", "cangen")
    tmp = tmp_path_factory.mktemp("hostile")
    stats = {n: tmp / f"{n}.json" for n in ("log", "plant", "firmware")}
    clock = ["--time-scale", f"{TIME_SCALE:g}"]
    procs = Procs()
    done: dict = {"tmp": tmp}
    fb = codec(dbc.PLANT_FEEDBACK_ID)
    try:
        log = procs.start(
            "log", cli("log", str(tmp / "bus.log"), *BUS, "--stats", str(stats["log"]))
        )
        log.wait_ready(HANG_S)
        nodes = {
            n: procs.start(
                n, cli(n, *BUS, *clock, "--scenario", "paper-tracking", "--stats", str(stats[n]))
            )
            for n in ("plant", "firmware")
        }
        for p in nodes.values():
            p.wait_ready(HANG_S)
        _wait(lambda: _stats(stats["firmware"]).get("ticks", 0) > 10, "the firmware's ticks")
        valve = dbc.VALVE_COMMAND_ID
        can_util("cansend", VCAN, f"{valve:08X}#0000000000000000")  # 29 bits, the command's id
        can_util("cansend", VCAN, _frame(valve, b"\x00"))  # a command one byte long
        # a burst of a foreign identifier, 1 ms apart: 100 frames fit every socket's buffer
        can_util("cangen", VCAN, "-I", "7A0", "-L", "8", "-n", "100", "-g", "1")
        fb_id, fb_len = f"{dbc.PLANT_FEEDBACK_ID:03X}", str(fb.length)
        can_util("cangen", VCAN, "-I", fb_id, "-L", fb_len, "-D", "r", "-n", "100", "-g", "0")
        can_util("cansend", VCAN, "20000040#0000000000000000")  # an error frame: bus-off
        before = _stats(stats["firmware"]).get("frames_received", 0)
        subprocess.run(["ip", "link", "set", VCAN, "down"], check=True, timeout=60)
        _wait(lambda: _stats(stats["plant"]).get("send_errors", 0) > 0, "a send on the downed link")
        _wait(lambda: _stats(stats["firmware"]).get("tx_failures", 0) > 0, "the firmware's too")
        subprocess.run(["ip", "link", "set", VCAN, "up"], check=True, timeout=60)
        _wait(
            lambda: _stats(stats["firmware"]).get("frames_received", 0) > before + 20,
            "frames after the link came back",
        )
        # the firmware answers XCP at its ticks, TIME_SCALE x 10 ms apart: the timeout scales
        timeout = ["--timeout", f"{0.5 * TIME_SCALE:g}"]
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            done["gains_get"] = main(["gains", "get", *timeout, *BUS])
            done["gains_set"] = main(["gains", "set", *timeout, "pid_kp=120.5", *BUS])
        done["gains_said"] = err.getvalue()
        done["rc"] = {n: p.stop(signal.SIGTERM, HANG_S) for n, p in {**nodes, "log": log}.items()}
        done["final"] = {n: json.loads(p.lines[-1]) for n, p in {**nodes, "log": log}.items()}
        done["trace"] = read(tmp / "bus.log")
    finally:
        procs.close()
    return done


def test_node_programs_run_on_vcan0_through_it_all_and_stop_cleanly(hostile) -> None:
    assert hostile["rc"] == {"plant": 0, "firmware": 0, "log": 0}
    for name in ("plant", "firmware"):
        final = hostile["final"][name]
        assert final["stopped_by"].startswith("signal") and final["ticks"] > 10, name
        assert final["acceptance_filter"] == "kernel" and final["receive_stamps"] == "kernel"


def test_a_29_bit_frame_with_the_commands_bits_is_dropped_and_counted(hostile) -> None:
    assert hostile["final"]["plant"]["dropped"].get("extended") == 1


def test_a_command_of_the_wrong_length_is_rejected_and_counted(hostile) -> None:
    assert hostile["final"]["plant"]["rejected"].get("length") == 1


def test_foreign_identifiers_stop_at_the_kernels_filter_and_reach_the_logger(hostile) -> None:
    assert hostile["final"]["log"]["frames_by_id"]["0x7A0"] == 100
    assert hostile["final"]["firmware"]["ignored_frames"] == 0
    assert sum(1 for r in hostile["trace"] if r.can_id == 0x7A0) == 100


def test_a_burst_of_random_feedback_is_rejected_and_counted(hostile) -> None:
    """100 frames of random data on PLANT_FEEDBACK's identifier, back to back: a random
    CRC passes one time in 256, so nearly all are refused (by CRC or the counter rule)."""
    rejected = hostile["final"]["firmware"]["rejected"]
    assert sum(rejected.values()) >= 90, rejected


def test_a_bus_off_error_frame_is_counted_by_every_node(hostile) -> None:
    for name in ("plant", "firmware", "log"):
        assert hostile["final"][name]["error_frames"] == {"bus_off": 1}, name
    assert hostile["final"]["firmware"]["dropped"].get("error") == 1


def test_the_link_going_down_is_counted_and_the_nodes_carry_on(hostile) -> None:
    """Every send while vcan0 is down fails, and each node counts it (the plant's
    ``send_errors``, the firmware's ``tx_failures``); the fixture saw frames after the link
    came back.  The kernel also tells each socket of the loss once, as ENETDOWN on whichever
    call comes first: a receive (``bus_errors``) or a send (sock_error in the send path).
    Which one is a race, so ``bus_errors`` is only said, not required (CI: 0 once)."""
    plant, fw = hostile["final"]["plant"], hostile["final"]["firmware"]
    assert plant["send_errors"] >= 1  # its feedback, while vcan0 was down
    assert fw["tx_failures"] >= 1  # its status and commands, while vcan0 was down


def test_gains_reads_and_changes_the_firmwares_set_over_xcp_on_vcan0(hostile) -> None:
    assert hostile["gains_get"] == 0 and hostile["gains_set"] == 0, hostile["gains_said"]


# -- canplayer replays a recorded run into a firmware node ------------------------------------


def test_canplayer_replays_a_recorded_run_into_a_firmware_node(process_run, tmp_path) -> None:
    """The host's and the plant's frames of the first 3 s of the recorded run, replayed
    with their own timing: a firmware booted for the scenario takes every one, runs the
    loop, and answers each position with a command."""
    can_utils("canplayer")
    inputs = {dbc.SETPOINT_ID, dbc.PLANT_FEEDBACK_ID, dbc.EXPERIMENT_ID, dbc.EXPERIMENT_INFO_ID}
    lines = process_run["candump"].read_text().splitlines()
    t0 = float(lines[0].split(")")[0].lstrip("("))
    keep = [
        ln
        for ln in lines
        if int(ln.split()[2].split("#")[0], 16) in inputs
        and float(ln.split(")")[0].lstrip("(")) - t0 < 3.0 * TIME_SCALE
    ]
    replay = tmp_path / "replay.log"
    replay.write_text("\n".join(keep) + "\n")
    fed = sum(1 for ln in keep if ln.split()[2].startswith(f"{dbc.PLANT_FEEDBACK_ID:03X}#"))
    stats = tmp_path / "firmware.json"
    procs = Procs()
    try:
        log = procs.start("log", cli("log", str(tmp_path / "out.log"), *BUS))
        fw = procs.start(
            "firmware",
            cli("firmware", *BUS, "--time-scale", f"{TIME_SCALE:g}", "--scenario", "paper-tracking",
                "--stats", str(stats)),
        )  # fmt: skip
        log.wait_ready(HANG_S)
        fw.wait_ready(HANG_S)
        subprocess.run(["canplayer", "-I", str(replay)], check=True, timeout=HANG_S)
        assert fw.stop(signal.SIGTERM, HANG_S) == 0
        assert log.stop(signal.SIGTERM, HANG_S) == 0
        final = json.loads(fw.lines[-1])
    finally:
        procs.close()
    if fed <= 250 and process_run["status"] == exit_status(Verdict.INCONCLUSIVE):
        # the recorded run's own bench missed real time (CI's VM once: 245 positions)
        pytest.skip(f"the recorded run, INCONCLUSIVE, gave {fed} positions in its first 3 s")
    assert fed > 250
    pe = final["period_error_ms"]
    period_ms = dbc.PERIOD_S * TIME_SCALE * 1e3
    why = time_not_kept({"firmware period error p99": (pe and pe["p99"], period_ms / 4)})
    if why is not None:
        pytest.skip(why)
    assert final["rejected"] == {}, final["rejected"]  # every replayed frame passed E2E
    out = read(tmp_path / "out.log")
    db = dbc.load()
    states = {
        str(db.decode_message(r.can_id, r.data)["NodeState"])
        for r in out
        if r.can_id == dbc.CONTROLLER_STATUS_ID
    }
    assert "RUN" in states, states
    commands = sum(1 for r in out if r.can_id == dbc.VALVE_COMMAND_ID)
    assert commands >= 0.9 * fed, (commands, fed)
