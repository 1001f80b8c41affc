"""``pneubench run --processes``: every node its own process, stopped and killed.

These tests run real processes on the wall clock, so they assert behaviour
only (states, counters, complete files), never timing figures: CI machines
are noisy.  They wait on events (a process's exit, a file appearing), with
timeouts that only bound a hang.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest

import dbc
from firmware_model import e2e
from host.analysis.trace import read
from host.analysis.verdict import Verdict, exit_status
from tests.helpers.procutil import (
    assert_verdict_or_bench_missed,
    bench_missed,
    cli,
    expect_in_real_time,
    run_processes_cli,
)

pytestmark = [pytest.mark.processes, pytest.mark.realtime]

HANG_S = 120.0
pytestmark = [pytest.mark.slow, pytest.mark.processes, pytest.mark.realtime]


def run_cli(*args: str, timeout: float = HANG_S) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cli(*args), capture_output=True, text=True, timeout=timeout)


def run_processes(*args: str, timeout: float = HANG_S) -> subprocess.CompletedProcess[str]:
    """``pneubench run --processes ARGS``: skipped where the nodes could not start in time."""
    return run_processes_cli("run", "--processes", *args, timeout=timeout)


def metrics_of(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def assert_truthful_exit(r: subprocess.CompletedProcess[str], out: Path) -> dict:
    """A real-time run on a shared machine may stall into SAFE: then it must say so.

    The exit status is the verdict's (PASS 0, FAIL 1, INCONCLUSIVE 3 where the bench missed
    its deadlines), the reasons on stderr when it is not PASS; never PASS unless clean.
    """
    m = metrics_of(out)
    verdict = Verdict.parse(m["verdict"])
    assert r.returncode == exit_status(verdict), r.stderr
    if verdict is not Verdict.PASS:
        assert r.stderr.startswith(verdict.name) or f"\n{verdict.name}:" in r.stderr, r.stderr
    assert m["clean"] or verdict is not Verdict.PASS
    return m


def wait_for(predicate, what: str, timeout: float = HANG_S) -> None:  # noqa: ANN001
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)  # polling for an event, not timing anything


@pytest.fixture(scope="module")
def tracking_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("processes") / "paper-tracking"
    r = run_processes("--out", str(out), "--quiet")
    assert_truthful_exit(r, out)
    return out


@pytest.mark.slow
def test_paper_tracking_across_processes_settles_within_2mm(tracking_run: Path) -> None:
    m = metrics_of(tracking_run)
    assert m["processes"] is True and m["interrupted"] is False
    assert m["sim_time_s"] == pytest.approx(20.0)
    interrupted = [e for e in m["events"] if e["kind"] in ("safe_entry", "fault", "silent")]
    assert m["within_2mm"] == (m["tracking_within_2mm"] and len(interrupted) == 0)
    assert m["verdict"] != "PASS" or (m["clean"] and m["within_2mm"])  # never a broken PASS
    # every SAFE entry the trace shows was re-armed by the host; the firmware's `timeouts`
    # counts feedback timeouts only, so a stall that timed the setpoint out first is not in it
    safe = [e for e in m["events"] if e["kind"] == "safe_entry"]
    assert m["nodes"]["firmware"]["timeouts"] <= len(safe)
    assert m["clean"] or m["verdict"] != "PASS"
    # tracking that left the band with nothing interrupting it is the firmware's, unless the
    # bench missed real time (a helper's run at load 10 did, with no SAFE entry)
    expect_in_real_time(m["within_2mm"] or bool(interrupted), "within 2 mm unless stopped", m)
    expect_in_real_time(m["nodes"]["host"]["rearms"] == len(safe), "every SAFE re-armed", m)
    # a machine stall longer than the 30 ms feedback timeout may send the firmware to SAFE;
    # the host re-arms it, and it ends the run in control
    expect_in_real_time(m["nodes"]["firmware"]["state"] == "RUN", "the firmware ends in RUN", m)
    expect_in_real_time(m["tracking_within_2mm"] is True, "tracking within +-2 mm", m)


def test_the_process_run_writes_the_same_outputs_as_the_bench(tracking_run: Path) -> None:
    assert (tracking_run / "trace.blf").is_file()
    assert (tracking_run / "tracking.png").is_file()
    assert (tracking_run / "timing.png").is_file()  # round trip and plant jitter per period
    records = read(tracking_run / "trace.blf")
    ids = {r.can_id for r in records}
    assert {
        dbc.PLANT_FEEDBACK_ID,
        dbc.VALVE_COMMAND_ID,
        dbc.SETPOINT_ID,
        dbc.CONTROLLER_STATUS_ID,
        dbc.CONTROLLER_TIMING_ID,
    } <= ids
    assert all(e2e.check(r.can_id, r.data) for r in records if r.can_id < 0x7F0)


def test_every_node_reports_its_timing(tracking_run: Path) -> None:
    m = metrics_of(tracking_run)
    timing = m["timing"]
    for node in ("plant", "firmware", "host"):
        pe = timing[node]["period_error_ms"]
        assert pe["p50"] <= pe["p99"] <= pe["max"] and isinstance(timing[node]["overruns"], int)
        ns = timing[node]["not_scheduled_ms"]  # the kernel's run-queue wait, every period
        assert ns["n"] == pe["n"] - 1 and ns["p50"] <= ns["max"]
        expect_in_real_time(pe["n"] >= 2000, f"{node}: 2000 periods", m)
    for view in (
        timing["plant"]["reply_latency_ms"],
        timing["firmware"]["reply_latency_ms"],
        timing["bus_reply_latency_ms"],
    ):
        assert 0 < view["p50"] <= view["max"]
        expect_in_real_time(view["n"] >= 1900, "a reply in 1900 of 2000 periods", m)
    reported = timing["firmware_reported"]
    assert reported["frames"] >= 19  # CONTROLLER_TIMING once a second
    assert reported["worst_PeriodErrorMax_ms"] >= reported["worst_PeriodErrorP99_ms"] >= 0


def test_the_run_says_what_scheduling_it_got_and_who_made_each_late_frame_late(
    tracking_run: Path,
) -> None:
    m = metrics_of(tracking_run)
    sched = m["scheduling"]
    assert set(sched["nodes"]) == {"log", "plant", "firmware", "host", "bus-server"}
    assert "\n" not in sched["note"]
    assert sched["note"].startswith("NOT real time") is (not sched["real_time"])
    timing = m["timing"]
    frames = timing["late_frames"]
    assert timing["late_frames_total"] == sum(v["late_frames"] for v in timing["sides"].values())
    assert all(f["side"] in ("bench", "firmware", "kill", "unknown") and f["cause"] for f in frames)
    assert (
        m["deadline_misses"]
        == timing["deadline_misses_in_scenario"]
        == sum(v["deadline_misses"] for v in timing["sides"].values())
    )
    nobody = bench_missed(m) is None and "firmware" not in timing["sides"]
    assert (timing["missed_by"] is None) is nobody
    # the run's own model firmware, stepped in microseconds: nothing is its side's
    assert "firmware" not in timing["sides"], frames[:5]


def _start_run(out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        cli("run", "--processes", "--out", str(out), "--quiet", "--no-plots", *args),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _host_has_ticked(out: Path) -> bool:
    try:
        return json.loads((out / "nodes" / "host.json").read_text())["setpoints_sent"] > 20
    except (OSError, ValueError, KeyError):
        return False


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_every_node_cleanly_and_keeps_the_trace(tmp_path: Path, signum: int) -> None:
    out = tmp_path / "run"
    proc = _start_run(out, "--trace", "trace.asc")
    try:
        wait_for(lambda: _host_has_ticked(out), "the host's first setpoints")
        os.killpg(proc.pid, signum)  # a terminal's Ctrl-C goes to the whole group
        _, err = proc.communicate(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    m = metrics_of(out)
    assert m["interrupted"] is True
    for node in ("plant", "firmware", "host", "log"):
        assert m["nodes"][node]["stopped_by"].startswith("signal"), node
    records = read(out / "trace.asc")  # an ASC file cut short would not read back
    assert len(records) == m["nodes"]["log"]["frames"]


def _run_killing(tmp_path: Path, node: str) -> tuple[dict, Path]:
    """A 3 s process run in which ``node`` is killed with SIGKILL at t = 1 s: metrics, outputs."""
    out = tmp_path / "run"
    r = run_processes(
        "--duration",
        "3",
        "--kill",
        f"{node}@1.0",
        "--out",
        str(out),
        "--quiet",
        "--no-plots",
    )
    # the shipped scenario expects a clean run, and a killed node is not one: a FAIL the
    # bench's timing cannot excuse (a kill is no late frame), exit status 1
    assert r.returncode == 1, r.stderr
    assert "FAIL" in r.stderr and "nodes killed: 1" in r.stderr
    m = metrics_of(out)
    assert m["verdict"] == "FAIL" and m["clean"] is False and m["within_2mm"] is False
    assert any(e["kind"] == "kill" and e["node"] == node for e in m["events"])
    return m, out


@pytest.mark.slow
def test_a_killed_firmware_leaves_the_plant_at_0v(tmp_path: Path) -> None:
    m, out = _run_killing(tmp_path, "firmware")
    assert [k["node"] for k in m["kills"]] == ["firmware"]
    plant = m["nodes"]["plant"]
    # the kill's timeout holds to the end; a machine stall before it may have added one more
    assert plant["valve_timeouts"] >= 1 and plant["valve_timeout_now"] is True
    assert m["nodes"]["host"]["missing_status"] >= 100  # 1 s and more of silence, counted
    fb = dbc.load().get_message_by_frame_id(dbc.PLANT_FEEDBACK_ID)
    flags = [
        fb.decode(r.data)["ValveTimeout"]
        for r in read(out / "trace.blf")
        if r.can_id == dbc.PLANT_FEEDBACK_ID
    ]
    assert flags[-1] == 1 and 0 in flags


@pytest.mark.slow
def test_a_killed_plant_sends_the_firmware_to_safe(tmp_path: Path) -> None:
    m, _ = _run_killing(tmp_path, "plant")
    fw = m["nodes"]["firmware"]
    assert fw["state"] == "SAFE" and fw["fault_flags"] & 1  # feedback timeout
    assert m["nodes"]["host"]["firmware_state"] == "SAFE"
    # the kill's SAFE entry: one, within the feedback timeout and a few periods of jitter
    (kill,) = [e["t_s"] for e in m["events"] if e["kind"] == "kill"]
    safe = [e for e in m["events"] if e["kind"] == "safe_entry"]
    after = [e for e in safe if e["t_s"] >= kill]
    assert len(after) == 1, safe
    expect_in_real_time(after[0]["t_s"] - kill <= 0.1, "SAFE within 0.1 s of the kill", m)
    # a machine stall before the kill may have timed the feedback out too (counted, re-armed,
    # shown). Every SAFE entry was re-armed (its pulse repeated each second) and SAFE holds
    # without feedback. Why the kill's entry came is the fault flags' to say: an event's
    # reason comes from status frames, which a stall may have cut short
    assert 1 <= fw["timeouts"] <= len(safe)
    assert m["nodes"]["host"]["rearms"] == len(safe)


@pytest.mark.slow
def test_a_killed_host_sends_the_firmware_to_safe(tmp_path: Path) -> None:
    m, _ = _run_killing(tmp_path, "host")
    assert m["interrupted"] is True  # the scenario did not finish
    fw = m["nodes"]["firmware"]
    assert fw["state"] == "SAFE" and fw["fault_flags"] & 2  # setpoint timeout


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, message",
    [
        (["--kill", "logger@1"], "unknown node"),
        (["--kill", "firmware@99"], "within the scenario"),
        (["--kill", "firmware"], "NODE@SECONDS"),
        (["-i", "virtual", "-c", "x"], "inside one process"),
        (["-i", "inprocess", "-c", "x"], "inside one process"),
        (["--no-trace"], "in-process runs only"),
        (["--clock", "lockstep"], "wall clock"),
        (["--time-scale", "0.5"], "argument --time-scale"),
    ],
)
def test_bad_process_options_are_refused_in_one_line(
    tmp_path: Path, args: list[str], message: str
) -> None:
    out = tmp_path / "bad"
    r = run_cli("run", "--processes", "--out", str(out), "--quiet", *args, timeout=60)
    assert r.returncode == 2
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (out / "metrics.json").exists()


@pytest.mark.slow
def test_kill_needs_processes(tmp_path: Path) -> None:
    r = run_cli("run", "--kill", "plant@1", "--out", str(tmp_path / "x"), "--quiet", timeout=60)
    assert r.returncode == 2 and "--processes" in r.stderr


def _env_without_can(home: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["HOME"] = str(home)  # no ~/.canrc or ~/can.conf of the user's
    env.update(extra)
    return env


@pytest.mark.slow
def test_a_node_without_bus_options_or_configuration_says_so(tmp_path: Path) -> None:
    r = subprocess.run(
        cli("plant", "--duration", "1"),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        env=_env_without_can(tmp_path),
    )
    assert r.returncode == 2
    assert "no CAN bus given" in r.stderr and len(r.stderr.strip().splitlines()) == 1


class BusServer(NamedTuple):
    proc: subprocess.Popen[str]
    url: str


@pytest.fixture
def bus_server() -> Iterator[BusServer]:
    """``pneubench bus-server --port 0``, its URL read; stopped at teardown if still up."""
    proc = subprocess.Popen(cli("bus-server", "--port", "0"), stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        yield BusServer(proc, proc.stdout.readline().strip())
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)


@pytest.mark.slow
def test_run_processes_joins_the_bus_python_can_configuration_names(
    tmp_path: Path, bus_server: BusServer
) -> None:
    url = bus_server.url
    assert url.startswith("ws://127.0.0.1:")
    out = tmp_path / "joined"
    r = subprocess.run(
        cli("run", "--processes", "--duration", "1", "--out", str(out), "--quiet", "--no-plots"),
        capture_output=True,
        text=True,
        timeout=HANG_S,
        env=_env_without_can(tmp_path, CAN_INTERFACE="remote", CAN_CHANNEL=url),
    )
    if r.returncode == 2 and "did not start within" in r.stderr:
        pytest.skip(f"the node processes did not start in time here: {r.stderr.strip()}")
    m = assert_truthful_exit(r, out)
    assert m["bus"] == {"interface": "remote", "channel": url}
    assert not (out / "nodes" / "bus-server.err").exists()  # it started no server
    expect_in_real_time(m["nodes"]["firmware"]["state"] == "RUN", "the firmware in RUN", m)


@pytest.mark.slow
def test_the_bus_server_listens_on_loopback_only(bus_server: BusServer) -> None:
    port = int(bus_server.url.rsplit(":", 1)[1].rstrip("/"))
    listening = Path("/proc/net/tcp").read_text().splitlines()[1:]
    local = [ln.split()[1] for ln in listening if ln.split()[3] == "0A"]  # LISTEN
    assert f"0100007F:{port:04X}" in local  # 127.0.0.1, not 0.0.0.0
    assert f"00000000:{port:04X}" not in local
    bus_server.proc.terminate()
    assert bus_server.proc.wait(timeout=30) == 0


@pytest.mark.slow
def test_a_node_whose_bus_server_dies_says_so_in_one_line_and_keeps_its_figures(
    tmp_path: Path, bus_server: BusServer
) -> None:
    stats = tmp_path / "plant.json"
    plant = subprocess.Popen(
        cli("plant", "-i", "remote", "-c", bus_server.url, "--stats", str(stats)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(stats.exists, "the plant's first figures")
        bus_server.proc.terminate()
        bus_server.proc.wait(timeout=30)
        _, err = plant.communicate(timeout=HANG_S)
    finally:
        if plant.poll() is None:
            plant.kill()
    assert plant.returncode == 2
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert errors == [errors[0]] and "the CAN bus failed" in errors[0]
    assert "Traceback" not in err
    assert json.loads(stats.read_text())["ticks"] > 0


@pytest.mark.slow
def test_nodes_take_a_python_can_config_context(tmp_path: Path, bus_server: BusServer) -> None:
    """``--config-context BENCH`` reads ``CAN_INTERFACE_BENCH``/``CAN_CHANNEL_BENCH``."""
    env = _env_without_can(tmp_path, CAN_INTERFACE_BENCH="remote", CAN_CHANNEL_BENCH=bus_server.url)
    plant = subprocess.Popen(
        cli("plant", "--config-context", "BENCH"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        trace = tmp_path / "five.log"
        r = subprocess.run(
            cli("log", str(trace), "--config-context", "BENCH", "--max-frames", "5"),
            capture_output=True,
            text=True,
            timeout=HANG_S,
            env=env,
        )
        assert r.returncode == 0, r.stderr
        records = read(trace)
        assert len(records) == 5 and {x.can_id for x in records} == {dbc.PLANT_FEEDBACK_ID}
    finally:
        plant.terminate()
        plant.wait(timeout=30)


def test_report_of_a_process_trace_agrees_with_the_run(tracking_run: Path, tmp_path: Path) -> None:
    """Frames of one period at different phases land in one tick (anchored on the plant's)."""
    r = run_cli(
        "report",
        str(tracking_run / "trace.blf"),
        "--out",
        str(tmp_path),
        "--quiet",
        "--no-plots",
        timeout=60,
    )
    assert r.returncode in (0, 1, 3), r.stderr  # a verdict, not a broken report
    rep, run = metrics_of(tmp_path), metrics_of(tracking_run)
    for key in ("rise_time_s", "overshoot_pct", "settling_time_s", "within_2mm"):
        assert rep[key] == run[key], key
    # the trace alone says which experiment it was, and on which clock
    assert rep["scenario"] == "paper-tracking" and rep["clock"] == "realtime"
    assert rep["sim_time_s"] == run["sim_time_s"]
    assert rep["ticks_missing"]["setpoint"] == run["ticks_missing"]["setpoint"]
    # the trace alone cannot tell the bench's misses from the firmware's: where the run's
    # bench missed (a busy machine: a SAFE entry from a feedback timeout), the report's FAIL
    # is that, and the run's own verdict says so; on time, the report must pass
    expect_in_real_time(r.returncode == 0, f"the report passes ({r.stderr.strip()})", run)
    assert rep["ise_m2s"] == pytest.approx(run["ise_m2s"], rel=1e-3)


def test_metrics_of_a_process_run_follow_the_schema(tracking_run: Path) -> None:
    from tests.helpers.schema import validate

    validate(metrics_of(tracking_run))


@pytest.mark.slow
def test_the_c_firmware_across_processes_keeps_within_2mm_and_takes_xcp_pushes(
    tmp_path: Path,
) -> None:
    """``--firmware c`` in its own process (``pneubench firmware --impl c``) on the wall clock:
    the same loop within +-2 mm as the model, one push applied and one refused over XCP."""
    from tests.helpers.c_twin import need_c
    from tests.helpers.procutil import ROOT

    need_c()
    out = tmp_path / "c-firmware"
    scenario = str(ROOT / "tests" / "golden" / "gain-change.toml")
    r = run_processes("--firmware", "c", "--scenario", scenario, "--out", str(out))
    m = metrics_of(out)
    # the scenario expects a clean run by default, and the firmware refuses one of its pushes:
    # FAIL, on the refusal alone (a miss of the bench's leaves its other checks unjudged)
    assert_verdict_or_bench_missed(r, m, allowed=("FAIL",))
    failed = [c for c in m["judgement"]["checks"] if c["verdict"] == "FAIL"]
    assert failed and all("refused" in c["detail"] for c in failed), failed
    fw = m["nodes"]["firmware"]
    assert fw["implementation"] == "c" and fw["xcp_frames_in"] > 0
    assert "firmware" not in m["timing"]["sides"], m["timing"]["late_frames"][:5]
    # a machine stall may send it to SAFE (a feedback or a setpoint timeout; only the first
    # is counted in timeouts); the host re-arms every entry, and it ends the run in control
    safe = [e for e in m["events"] if e["kind"] == "safe_entry"]
    assert len(safe) >= fw["timeouts"]
    expect_in_real_time(len(safe) == m["nodes"]["host"]["rearms"], "every SAFE re-armed", m)
    expect_in_real_time(m["tracking_within_2mm"] is True, "tracking within +-2 mm", m)
    expect_in_real_time(fw["state"] == "RUN", "the C firmware ends in RUN", m)
    applied, refused = m["gain_changes"]
    assert applied["applied"] is True
    assert refused["applied"] is False and "saturation bound" in refused["rejected"]


def test_nodes_slower_to_start_than_the_lead_still_start_together_on_one_epoch(
    tmp_path: Path,
) -> None:
    """Issue 25: at a load average of 7-13 the node processes took longer to start than the
    5 s the run allowed, and the run failed ("the nodes took longer than 5 s to start").
    Every node here takes 6 s more to start (a sitecustomize that sleeps), and the run
    allows 0.5 s after the last ``ready``: scenario time 0 is fixed once every node is up."""
    slow = tmp_path / "slow"
    slow.mkdir()
    (slow / "sitecustomize.py").write_text("import time\ntime.sleep(6.0)\n")
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(slow))
    r = subprocess.run(
        cli("run", "--processes", "--duration", "1", "--startup-s", "0.5", "--out", str(out),
            "--quiet", "--no-plots"),
        capture_output=True, text=True, timeout=HANG_S + 60, env=env,
    )  # fmt: skip
    if r.returncode == 2 and "did not start within" in r.stderr:
        pytest.skip(f"the node processes did not start in time here: {r.stderr.strip()}")
    assert "took longer" not in r.stderr, r.stderr
    m = assert_truthful_exit(r, out)
    assert all(t is not None and t >= 6.0 for t in m["start_up_s"].values()), m["start_up_s"]
    assert m["interrupted"] is False and m["nodes"]["host"]["setpoints_sent"] == 100
