"""Issue 29: the firmware on a processor: the Cortex-M4 image, its footprint, the emulated MCU on
its slcan link, lock-step and real time against it, and no QEMU left behind.

Every test here needs Debian's cross toolchain and qemu-system-arm (marker ``qemu``;
``.ci/run`` installs them where missing, so a missing tool fails these tests with the
packages to install rather than skipping them).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import can
import pytest

import dbc
from firmware_c import target
from firmware_model import nvm
from host.analysis.trace import read
from host.base.errors import DeviceError
from host.bench.lockstep import BenchOptions, run
from host.commands.cli import main
from host.gains import push
from host.nodes.qemu import EmulatedMcu, emulated_mcu
from host.scenarios.scenario import initial_params, load
from tests.helpers.procutil import HANG_S, ROOT, assert_verdict_or_bench_missed, cli

pytestmark = pytest.mark.qemu


@pytest.fixture(scope="module")
def image() -> target.Image:
    return target.image()


def _recv(bus: can.BusABC, can_id: int, timeout: float = 2.0) -> can.Message | None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = bus.recv(timeout=0.1)
        if msg is not None and msg.arbitration_id == can_id:
            return msg
    return None


# ---- the image and its footprint ---------------------------------------------------------


@pytest.mark.slow
def test_the_maps_modules_add_up_to_arm_none_eabi_size(image: target.Image) -> None:
    fp = target.footprint(image)  # raises if the map file and `size` disagree
    assert fp.flash == fp.size_totals["text"] + fp.size_totals["data"]
    assert fp.flash <= target.FLASH_BYTES and fp.ram <= target.RAM_BYTES
    for module in target.FIRMWARE_MODULES:
        assert fp.modules[module].code > 0, module  # every firmware source is in the image


@pytest.mark.slow
def test_the_image_links_no_c_library(image: target.Image) -> None:
    archives = {
        line.split("(")[0].strip().rsplit("/", 1)[-1]
        for line in image.map_file.read_text().splitlines()
        if ".a(" in line
    }
    assert archives <= {"libgcc.a"}, archives


def test_no_cross_toolchain_is_one_line_naming_the_debian_packages(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))  # no arm-none-eabi-* here
    assert main(["firmware-c", "build", "--target", "cortex-m4", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    for package in target.DEBIAN_PACKAGES:
        assert package in err[0]


@pytest.mark.parametrize(
    "argv",
    [["run", "--firmware", "qemu", "--quiet"], ["firmware", "--target", "qemu", "--duration", "1"]],
)
def test_no_qemu_is_one_line_naming_the_debian_package(
    argv: list[str],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))
    assert main([*argv, *(["--out", str(tmp_path / "r")] if argv[0] == "run" else [])]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "qemu-system-arm" in err[0] and "apt-get install" in err[0]
    assert not (tmp_path / "r").exists()


# ---- the link ----------------------------------------------------------------------------


@pytest.mark.slow
def test_python_cans_slcan_interface_reaches_the_firmware(image: target.Image) -> None:
    with emulated_mcu(trigger="frame") as mcu:
        bus = can.Bus(**mcu.bus_config())
        try:
            assert bus.get_version(2.0) == (1, 1)
            bus.send(
                can.Message(
                    arbitration_id=dbc.XCP_MASTER_ID, data=b"\xff\x00", is_extended_id=False
                )
            )
            answer = _recv(bus, dbc.XCP_SLAVE_ID)
            assert answer is not None and answer.data[0] == 0xFF  # XCP CONNECT: positive
            # frames a classic controller would not deliver: answered, never given to the node
            bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=True))
            bus.send(can.Message(arbitration_id=0x12, is_remote_frame=True, is_extended_id=False))
            bus.send(
                can.Message(arbitration_id=0x12, data=bytes(12), is_fd=True, is_extended_id=False)
            )
            bus.send(
                can.Message(arbitration_id=dbc.XCP_MASTER_ID, data=b"\xfe", is_extended_id=False)
            )  # DISCONNECT, after those
            assert _recv(bus, dbc.XCP_SLAVE_ID) is not None
        finally:
            bus.shutdown()
        counters = mcu.figures().slcan
    assert counters["dropped_extended"] == 1
    assert counters["dropped_remote"] == 1
    assert counters["dropped_fd"] == 1
    assert counters["frames_in"] == 2  # the two XCP commands


@pytest.mark.slow
def test_an_image_that_does_not_boot_fails_with_one_line_in_time(tmp_path: Path) -> None:
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / target.ELF_NAME).write_bytes(b"\x7fELF" + bytes(60))
    img = target.Image(broken, {}, "0" * 64, "none")
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="emulated MCU .* exited"):
        EmulatedMcu(image=img).start(timeout_s=5.0)
    assert time.monotonic() - t0 < 5.0 + 2.0


@pytest.mark.slow
def test_a_uart_that_never_answers_fails_at_the_deadline(tmp_path: Path) -> None:
    src = tmp_path / "spin.c"
    src.write_text(
        "void reset(void) { for (;;) { } }\n"
        '__attribute__((section(".vectors"), used)) static void (*const v[2])(void) =\n'
        "    {(void (*)(void))0x20001000, reset};\n"
    )
    out = tmp_path / "spin"
    out.mkdir()
    subprocess.run(
        [
            target.CC,
            *target.ARCH_FLAGS,
            "-nostdlib",
            "-T",
            str(target.LINKER_SCRIPT),
            str(src),
            "-o",
            str(out / target.ELF_NAME),
        ],
        check=True,
    )
    img = target.Image(out, {}, "0" * 64, "none")
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="did not answer on its UART"):
        EmulatedMcu(image=img).start(timeout_s=1.5)
    assert 1.5 <= time.monotonic() - t0 < 1.5 + 3.0


# ---- lock-step, calibration, counts ------------------------------------------------------


def _lockstep(
    tmp: Path, firmware: str, scenario: str = "paper-tracking", **kw: object
) -> tuple[Path, dict[str, object]]:
    sc = load(scenario, **kw)  # type: ignore[arg-type]
    res = run(BenchOptions(scenario=sc, out_dir=tmp, plots=False, firmware=firmware, epoch_s=0.0))
    assert res.trace_path is not None
    return res.trace_path, res.metrics


@pytest.mark.slow
def test_lockstep_against_the_emulated_mcu_gives_the_model_firmwares_trace(
    tmp_path: Path,
) -> None:
    qemu_trace, m = _lockstep(tmp_path / "qemu", "qemu")
    model_trace, _ = _lockstep(tmp_path / "model", "python")
    ours, theirs = read(qemu_trace), read(model_trace)
    assert len(ours) == len(theirs) > 0
    assert [(r.t_s, r.can_id, r.data) for r in ours] == [(r.t_s, r.can_id, r.data) for r in theirs]
    assert m["clean"]
    fw = m["nodes"]["firmware"]  # type: ignore[index]
    assert fw["implementation"] == "external" and fw["mcu"]["ticks"] == 2000


@pytest.mark.slow
def test_gain_pushes_over_the_link_give_the_model_firmwares_trace(tmp_path: Path) -> None:
    """XCP calibration in lock-step over the slcan link: one push applied, one refused, and
    every frame (the XCP exchanges among them) the model firmware's."""
    scenario = str(ROOT / "tests" / "golden" / "gain-change.toml")
    qemu_trace, m = _lockstep(tmp_path / "qemu", "qemu", scenario)
    model_trace, m_model = _lockstep(tmp_path / "model", "python", scenario)
    ours, theirs = read(qemu_trace), read(model_trace)
    assert [(r.t_s, r.can_id, r.data) for r in ours] == [(r.t_s, r.can_id, r.data) for r in theirs]
    assert sum(1 for r in ours if r.can_id == dbc.XCP_SLAVE_ID) > 0
    assert m["gain_changes"] == m_model["gain_changes"]
    applied, refused = m["gain_changes"]  # type: ignore[misc]
    assert applied["applied"] is True and refused["applied"] is False


@pytest.mark.slow
def test_faults_that_keep_one_feedback_a_period_give_the_model_firmwares_trace(
    tmp_path: Path,
) -> None:
    """A bad CRC on the feedback and a lost setpoint, through the gateway to the MCU: every
    frame the model firmware's under the same faults; a silent plant is refused in one line."""
    from host.base.errors import UsageError
    from host.interfaces.faultspec import parse

    faults = (
        parse("bad-crc:ids=0x100,from=1.0,to=1.3"),
        parse("silent:node=host,ids=0x120,from=2.0,to=2.3"),
    )
    traces = []
    for fw in ("qemu", "python"):
        sc = load("paper-tracking", duration_s=3.0)
        opts = BenchOptions(
            scenario=sc, out_dir=tmp_path / fw, plots=False, firmware=fw, faults=faults, epoch_s=0.0
        )
        res = run(opts)
        assert res.trace_path is not None
        traces.append([(r.t_s, r.can_id, r.data) for r in read(res.trace_path)])
    assert traces[0] == traces[1] and len(traces[0]) > 0
    with pytest.raises(UsageError, match="withholds the plant's feedback.*frame trigger"):
        run(
            BenchOptions(
                scenario=load("paper-tracking", duration_s=1.0),
                out_dir=tmp_path / "refused",
                plots=False,
                firmware="qemu",
                faults=(parse("silent:node=plant,from=0.5,to=0.6"),),
            )
        )
    assert not (tmp_path / "refused" / "trace.blf").exists()


@pytest.mark.slow
def test_instructions_per_tick_are_the_same_in_every_run(tmp_path: Path) -> None:
    counts = []
    for i in range(2):
        _, m = _lockstep(tmp_path / str(i), "qemu", duration_s=1.0)
        counts.append(m["nodes"]["firmware"]["mcu"]["instructions_per_tick"])  # type: ignore[index]
    assert counts[0] == counts[1]
    assert 0 < counts[0]["min"] <= counts[0]["mean"] <= counts[0]["max"]


@pytest.mark.slow
def test_xcp_calibration_and_store_over_the_slcan_link(tmp_path: Path) -> None:
    image = tmp_path / "fw.nvm"
    start = initial_params(load("paper-tracking"))
    image.write_bytes(nvm.encode(start))
    kp = start.as_dict()["pid_kp_q16"] + (1 << 16)
    with emulated_mcu(trigger="timer", nvm=image) as mcu:
        bus = can.Bus(**mcu.bus_config())
        try:
            result = push(bus, {"pid_kp_q16": kp}, store=True)  # applied on its SysTick tick
        finally:
            bus.shutdown()
    assert result.after.as_dict()["pid_kp_q16"] == kp
    stored = nvm.decode(image.read_bytes())  # written by the MCU through semihosting
    assert stored.reason == "ok"
    assert stored.params.as_dict()["pid_kp_q16"] == kp


# ---- no QEMU left behind -----------------------------------------------------------------


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        out |= {int(p) for p in (task / "children").read_text().split()}
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_sigkill_of_the_mcu_node_takes_qemu_with_it(image: target.Image) -> None:
    parent = subprocess.Popen(
        cli("firmware", "--target", "qemu", "--duration", "60"),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    kids: set[int] = set()
    try:
        assert parent.stdout is not None
        assert parent.stdout.readline().strip() == b"ready"
        kids = _children(parent.pid)
        assert any("qemu-system-arm" in Path(f"/proc/{k}/cmdline").read_text() for k in kids)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + HANG_S
        while time.monotonic() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.05)
        assert not [k for k in kids if _alive(k)]
    finally:
        if parent.poll() is None:
            parent.kill()
        for k in kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)


# ---- real time, on its SysTick -----------------------------------------------------------


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.realtime
def test_the_emulated_mcu_runs_among_the_node_processes_on_its_systick(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    r = subprocess.run(
        cli(
            "run",
            "--processes",
            "--firmware",
            "qemu",
            "--duration",
            "5",  # paper-tracking's first step, whole (the next begins at 5.5 s)
            "--startup-s",
            "10",
            "--out",
            str(out),
            "--quiet",
            "--no-plots",
        ),
        capture_output=True,
        text=True,
        timeout=120,
    )
    if r.returncode == 2 and "did not start within" in r.stderr:
        pytest.skip(f"the nodes could not start in time here: {r.stderr.strip()}")
    m = json.loads((out / "metrics.json").read_text())
    assert_verdict_or_bench_missed(r, m, allowed=("PASS", "FAIL"))
    fw = m["nodes"]["firmware"]
    assert fw["implementation"] == "external" and fw["status_frames"] > 0
    assert fw["mcu"]["trigger"] == "timer" and fw["mcu"]["ticks"] > 0
    assert fw["mcu"]["instructions_per_tick"] is None  # real time: no instruction counting
    # the MCU's node and QEMU (which inherits it) get what the other nodes were granted
    sched = m["scheduling"]["nodes"]
    assert sched["firmware"]["policy"] == sched["plant"]["policy"], sched
    assert sched["firmware"]["priority"] == sched["plant"]["priority"], sched
    commands = [rec for rec in read(out / "trace.blf") if rec.can_id == dbc.VALVE_COMMAND_ID]
    assert commands, "no VALVE_COMMAND from the emulated MCU in the trace"
    health = next(c for c in m["judgement"]["checks"] if c["name"] == "bench kept real time")
    if health["verdict"] == "INCONCLUSIVE":  # QEMU's SysTick is this machine's scheduler too
        pytest.skip(f"real time not kept here ({health['detail']}): tracking not judged")
    assert m["clean"], m["problems"]
    assert m["tracking_within_2mm"] is True


# ---- the shipped bench suite on the emulated MCU -----------------------------------------

FRAME_TRIGGER_SKIPS = {
    "test_safe.py::test_feedback_loss_gives_safe_and_0v_within_the_timeout",
    "test_safe.py::test_safe_is_not_left_while_enable_stays_high",
    "test_safe.py::test_safe_is_left_after_enable_low_and_good_feedback_then_runs",
    "test_control.py::test_a_trial_with_a_safe_entry_is_not_learned_from",
    "test_e2e.py::test_a_counter_that_skipped_lost_frames_is_accepted",
    "test_e2e.py::test_feedback_of_the_wrong_length_is_refused",
}
"""The shipped tests whose faults withhold the plant's feedback or add feedback frames: the
MCU's clock in lock-step (the frame trigger) would stop or tick twice."""
NO_DAQ_SKIPS = {"test_measure.py::test_the_pid_terms_and_output_stay_in_their_bounds"}
"""The shipped tests that measure over XCP DAQ: the MCU's lock-step image offers calibration
only (firmware_c/mcu/main.c: DAQ on its timer)."""


@pytest.mark.slow
def test_the_shipped_suite_on_the_qemu_bench_file_gives_each_tests_true_verdict(
    tmp_path: Path,
) -> None:
    """`pneubench test --bench qemu`: every shipped test PASSes on the emulated MCU, but for
    those that need its clock to run without feedback (a declared skip, with the reason)."""
    out = tmp_path / "out"
    res = subprocess.run(
        cli("test", "--bench", "qemu", "-n", "2", "-q", "--no-bench-report",
            "--bench-out", str(out)),
        capture_output=True, text=True, timeout=3600,
    )  # fmt: skip
    data = json.loads((out / "results.json").read_text())
    assert res.returncode == 0, res.stdout + res.stderr  # PASS: skips do not make it worse
    tests = {t["nodeid"]: t for t in data["tests"]}
    skipped = {n for n, t in tests.items() if t["verdict"] == "SKIPPED"}
    assert skipped == FRAME_TRIGGER_SKIPS | NO_DAQ_SKIPS
    assert len(tests) >= 35 and {t["firmware"] for n, t in tests.items() if n not in skipped} == {
        "qemu"
    }
    for n in FRAME_TRIGGER_SKIPS:
        assert "frame trigger" in tests[n]["message"], tests[n]["message"]
    for n in NO_DAQ_SKIPS:
        assert "calibration only" in tests[n]["message"], tests[n]["message"]
    assert {t["verdict"] for n, t in tests.items() if n not in skipped} == {"PASS"}
    # a requirement with a skipped test is SKIPPED, never shown as passed
    assert (
        {r for r, v in data["requirements"].items() if v != "PASS"}
        == {r for n in skipped for r in tests[n]["requirements"]}
        == {"FW-SAFE-01", "FW-SAFE-03", "FW-E2E-03", "FW-E2E-04", "FW-LILC-02", "FW-CTRL-02"}
    )


def test_the_frame_trigger_refuses_exactly_the_faults_that_change_its_clock() -> None:
    from host.interfaces.faultspec import parse
    from host.nodes.gateway import frame_trigger_refusal

    refused = [
        "silent:node=plant,from=2.5,to=3.0",
        "drop:p=1,ids=0x100,from=2.5,to=2.52",
        "delay:p=1,ids=0x100",
        "duplicate:p=0.5",
        "malformed:kind=length,rate=3,ids=0x100",
        "send-fail:p=0.1",
    ]
    kept = [
        "bad-crc:ids=0x100,from=2.5,to=2.8",
        "freeze-counter:ids=0x100",
        "skip-counter:step=2,ids=0x100",
        "silent:node=host,ids=0x120",
        "drop:p=1,ids=0x120",
        "malformed:kind=extended,rate=3,ids=0x100/0x120",
        "malformed:kind=fd,rate=3,ids=0x100/0x120",
        "flood:rate=20",
    ]
    for text in refused:
        why = frame_trigger_refusal([parse(text)])
        assert why is not None and "frame trigger" in why, text
    assert frame_trigger_refusal([parse(t) for t in kept]) is None


def test_a_qemu_bench_file_in_real_time_is_refused_in_one_line(tmp_path: Path) -> None:
    from host.benchtest.benchfile import BenchFileError, loads

    with pytest.raises(BenchFileError, match=r"realtime with firmware = qemu.*--target qemu"):
        loads(
            b'[device]\nfirmware = "qemu"\n[clock]\nmode = "realtime"\n', path=tmp_path / "q.toml"
        )
    assert loads(b'[device]\nfirmware = "qemu"\n').device.firmware == "qemu"


# ---- the README's table ------------------------------------------------------------------


@pytest.mark.slow
def test_the_readmes_processor_table_is_the_one_measured_now(image: target.Image) -> None:
    """The README's table is `pneubench firmware-c cycles --markdown`'s, measured here (the
    counts are QEMU's deterministic instruction counts: the same at any load).  The stack's
    high-water mark moves with where the slcan line's interrupts land (CI once measured
    632-648 B against the README's 624-648 B): it must lie within the README's range, give
    or take :data:`~host.studies.mcu_cost.STACK_JITTER_B`."""
    from host.studies import mcu_cost

    lines = (ROOT / "README.md").read_text().splitlines()
    start = lines.index(mcu_cost.TABLE_HEAD)
    shown = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        shown.append(line)
    costs = [mcu_cost.measure(name) for name in mcu_cost.PLAN]
    assert all(c.clean for c in costs)
    measured = mcu_cost.summary_table(target.footprint(image), image.compiler, costs)
    assert shown[:-1] == measured[:-1]
    label = shown[-1].rsplit("|", 2)[0]
    found = re.search(r"\| ([\d,]+)(?:-([\d,]+))? B of 4,096 B \|$", shown[-1])
    assert measured[-1].startswith(label) and found, shown[-1]
    low = int(found[1].replace(",", ""))
    high = int((found[2] or found[1]).replace(",", ""))
    got = [c.stack_high_water_bytes for c in costs]
    jitter = mcu_cost.STACK_JITTER_B
    assert low - jitter <= min(got) and max(got) <= high + jitter, (shown[-1], got)
