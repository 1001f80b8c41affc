"""The C firmware's build: fresh generated files, warning-free C, sanitizers, no-compiler installs.

Tests that need a C compiler skip where there is none (the reason in one line)
and fail where there is one but the C twin is not built (tests/helpers/c_twin.py).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import firmware_c
from firmware_c import codegen
from tests.helpers.c_twin import need_c
from tests.helpers.procutil import ROOT, cli
from tests.helpers.verdicts import status_of

pytestmark = [pytest.mark.c]


def _need_cc() -> str:
    from firmware_c.toolchain import BuildError, cc

    try:
        return cc()
    except BuildError as exc:
        pytest.skip(f"no C compiler here: {exc}")


# ------------------------------------------------------------------ generated sources
def test_the_generated_codec_and_parameter_struct_are_fresh() -> None:
    stale = codegen.stale()
    assert stale == [], f"regenerate with `pneubench firmware-c generate`: {stale} are stale"


def test_a_changed_dbc_makes_the_generated_codec_stale(tmp_path: Path, monkeypatch) -> None:
    dbc_copy = tmp_path / "pneubench.dbc"
    text = (ROOT / "dbc" / "pneubench.dbc").read_text()
    dbc_copy.write_text(text.replace('[0|4] "enum" FIRMWARE', '[0|5] "enum" FIRMWARE', 1))
    monkeypatch.setattr(codegen, "_dbc_path", lambda: dbc_copy)
    assert {"pneubench.h", "pneubench.c"} <= set(codegen.stale())


def test_a_changed_parameter_table_makes_the_struct_stale(monkeypatch) -> None:
    from firmware_model import params

    changed = params.PARAMS[:-1]  # a row removed: the struct and its layout id change
    monkeypatch.setattr(params, "PARAMS", changed)
    assert {"fw_params.h", "fw_params.c"} <= set(codegen.stale())


def test_the_firmware_has_no_floating_point_codec_functions() -> None:
    """The rounding decision: cantools' Python rounds half to even, its generated C
    truncates; the firmware converts no physical value, so it has neither: the codec is
    generated without encode/decode, and the integer views round half away from zero."""
    header = (codegen.GENERATED_DIR / "pneubench.h").read_text()
    assert not re.findall(r"\w+_(?:en|de)code\(", header)  # no physical <-> raw conversion
    for src in firmware_c.FIRMWARE_SOURCES[:-1]:  # every source but the generated codec
        code = re.sub(r"/\*.*?\*/", "", src.read_text(), flags=re.DOTALL)
        assert not re.search(r"\b(?:double|float)\b", code), src.name


def test_the_tracking_error_rounds_half_away_from_zero_in_both() -> None:
    """10 um units: 15 um -> 2, -15 -> -2, 25 -> 3 (truncation: 1, -1, 2; half-even: 2, -2, 2)."""
    fc = need_c()
    from firmware_model import codec, e2e
    from firmware_model.hal import CanFrame, MemoryDriver
    from firmware_model.node import FirmwareNode

    for err_um, want in [(15, 2), (-15, -2), (25, 3), (-25, -3), (14, 1)]:
        seen = []
        for make in (FirmwareNode, fc.CFirmwareNode):
            drv = MemoryDriver()
            node = make(drv)
            for k in range(3):
                sp = bytearray(codec.setpoint_pack(codec.Setpoint(0, k, 1, 0, 0, 51_000)))
                e2e.protect(codec.SETPOINT_FRAME_ID, sp, k)
                pos = 51_000 - err_um
                fb = bytearray(
                    codec.plant_feedback_pack(codec.PlantFeedback(0, k, 0, 0, pos, 5000, 5000))
                )
                e2e.protect(codec.PLANT_FEEDBACK_FRAME_ID, fb, k)
                drv.rx += [CanFrame(0x120, bytes(sp)), CanFrame(0x100, bytes(fb))]
                node.tick()
            seen.append(codec.controller_status_unpack(drv.tx[-1].data).tracking_error)
        assert seen == [want, want], err_um


# ------------------------------------------------------------------ clean C, sanitizers
@pytest.mark.slow
def test_every_c_source_compiles_with_strict_warnings_as_errors() -> None:
    _need_cc()
    from firmware_c.toolchain import check_warnings

    assert len(check_warnings()) >= len(firmware_c.FIRMWARE_SOURCES) + 3


GAIN_CHANGE = ROOT / "tests" / "golden" / "gain-change.toml"


@pytest.fixture(scope="module")
def gain_change_trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lock-step run of gain-change with the Python firmware: commits, a refused set."""
    _need_cc()
    out = tmp_path_factory.mktemp("gain-change")
    r = subprocess.run(
        cli("run", "--scenario", str(GAIN_CHANGE), "--epoch", "0", "--out", str(out), "--quiet",
            "--no-plots"),
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert r.returncode == status_of(out / "metrics.json") == 1, r.stderr  # a refused set
    return out / "trace.blf"


@pytest.mark.slow
def test_a_scenario_with_xcp_pushes_replays_under_asan_and_ubsan(
    gain_change_trace: Path, tmp_path: Path
) -> None:
    """The whole firmware in C alone, under the sanitizers, on gain-change (commits, a refused
    set, 800 ticks): no report, and every frame it sends is the Python firmware's."""
    out = tmp_path / "replay.json"
    r = subprocess.run(
        cli("firmware-c", "replay", str(gain_change_trace), "--scenario", str(GAIN_CHANGE),
            "--sanitize", "--json", str(out)),
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["sanitized"] and res["sanitizer_report"] is None and res["identical"]
    assert res["ticks"] == 800 and res["frames_compared"] == 1600 and res["xcp_compared"] > 100
    assert "no sanitizer report" in r.stdout


@pytest.mark.slow
def test_replay_refuses_another_scenarios_trace(gain_change_trace: Path) -> None:
    r = subprocess.run(
        cli("firmware-c", "replay", str(gain_change_trace), "--scenario", "fast-cycle"),
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.startswith("error: the trace is of scenario hash") and r.stderr.count("\n") == 1


@pytest.mark.slow
def test_replay_finds_a_frame_the_c_would_not_send(gain_change_trace: Path, tmp_path: Path) -> None:
    """A trace edited at one firmware frame is reported as differing at that tick."""
    from host.analysis.trace import Record, open_record_writer, read

    records = read(gain_change_trace)
    i = [k for k, rec in enumerate(records) if rec.can_id == 0x110][300]
    bad = records[i]
    records[i] = Record(bad.t_s, bad.can_id, bytes([bad.data[0] ^ 1]) + bad.data[1:])
    edited = tmp_path / "edited.blf"
    writer = open_record_writer(edited)
    for rec in records:
        writer.write(rec, True)
    writer.stop()
    from firmware_c.toolchain import build_replay
    from host.bench.replay import replay
    from host.scenarios.scenario import load

    res = replay(edited, load(str(GAIN_CHANGE)), build_replay(tmp_path), sanitized=False)
    assert res.mismatch is not None and res.mismatch.startswith("tick 300:")


@pytest.mark.slow
def test_footprint_reports_code_and_static_ram_against_a_cortex_m4() -> None:
    _need_cc()
    from firmware_c.toolchain import footprint

    fp = footprint()
    assert fp.flash < 256 * 1024 and fp.static_ram < 64 * 1024
    assert fp.bss >= 8000  # the static node holds the learning ILC's 8000-byte trial
    assert set(fp.objects) >= {"fw_node", "fw_controllers", "pneubench", "main"}
    assert (fp.target == "cortex-m4") == fp.note.startswith("Cortex-M4")


# ------------------------------------------------------------------ without a compiler
def _without_the_extension(*args: str) -> subprocess.CompletedProcess[str]:
    code = (
        "import sys; sys.modules['firmware_c._fwc'] = None; "
        "from host.commands.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "argv",
    [["run", "--firmware", "c", "--quiet"], ["firmware", "--impl", "c", "--until", "0"]],
)
def test_without_the_c_build_the_c_firmware_is_refused_in_one_line(argv: list[str]) -> None:
    r = _without_the_extension(*argv)
    assert r.returncode == 2
    assert r.stderr.startswith("error: C firmware unavailable: the C firmware is not built")
    assert r.stderr.count("\n") == 1


@pytest.mark.slow
def test_without_the_c_build_status_says_why() -> None:
    r = _without_the_extension("firmware-c", "status")
    assert r.returncode == 1 and r.stdout.startswith("C firmware: unavailable: ")


@pytest.mark.slow
def test_a_failing_compiler_gives_an_install_without_the_c_and_a_note(tmp_path: Path) -> None:
    """setup.py's build_ext with a compiler that cannot run: the build succeeds without the
    extension and firmware_c/BUILD_FAILED.txt says why (what firmware_c.binding then reports)."""
    env = {**os.environ, "CC": str(tmp_path / "no-such-cc")}
    r = subprocess.run(
        [sys.executable, "setup.py", "-q", "build_ext", "--build-lib", str(tmp_path / "lib"),
         "--build-temp", str(tmp_path / "tmp")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "the C firmware was not built" in r.stderr
    note = tmp_path / "lib" / "firmware_c" / firmware_c.BUILD_FAILURE_NOTE
    assert note.read_text().strip()
    assert not list((tmp_path / "lib").rglob("_fwc*.so"))


@pytest.mark.slow
@pytest.mark.c
def test_a_measured_run_replays_under_asan_and_ubsan_with_every_dto(tmp_path: Path) -> None:
    """A --measure run of the Python firmware: the C's DAQ (setup, events, DTOs) under the
    sanitizers, every DTO byte for byte the model slave's."""
    _need_cc()
    out = tmp_path / "measured"
    r = subprocess.run(
        cli("run", "--scenario", "paper-tracking", "--epoch", "0", "--out", str(out), "--quiet",
            "--no-plots", "--measure", "law_output,ilc_memory,node_state,xcp_commits_applied"),
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    res_path = tmp_path / "replay.json"
    r = subprocess.run(
        cli("firmware-c", "replay", str(out / "trace.blf"), "--scenario", "paper-tracking",
            "--sanitize", "--json", str(res_path)),
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads(res_path.read_text())
    assert res["identical"] and res["sanitizer_report"] is None
    sent = json.loads((out / "metrics.json").read_text())["measurement"]["dtos_sent"]
    assert res["ticks"] == 2000 and res["dtos_compared"] == sent > 2000
