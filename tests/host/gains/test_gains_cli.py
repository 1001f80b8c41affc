"""``pneubench gains get|set|save|load`` against an in-process firmware slave on a virtual bus."""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator

import pytest

from firmware_model.controllers import learning_dc_ok
from firmware_model.params import Params
from host.commands.cli import main
from tests.helpers.firmware import TickingFirmware

Q16 = 1 << 16
_channels = itertools.count()


@pytest.fixture
def fw(interface: str) -> Iterator[tuple[TickingFirmware, list[str]]]:
    channel = f"gains-cli-{next(_channels)}"
    with TickingFirmware(interface, channel) as firmware:
        yield firmware, ["--interface", interface, "--channel", channel, "--timeout", "1"]


def test_get_prints_every_parameter(fw, capsys) -> None:
    firmware, bus = fw
    assert main(["gains", "get", *bus]) == 0
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert lines[0].split() == ["name", "value", "unit", "raw"]
    assert len(lines) == 1 + len(Params().as_dict())
    assert lines[1].split() == ["ilc_m0", "60", "V/m", "3932160"]  # the name `set` takes
    assert "_q16" not in out and "_mv" not in out


def test_get_rounds_to_the_resolution_and_aligns_the_columns(fw, capsys) -> None:
    _, bus = fw
    assert main(["gains", "get", *bus]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    row = next(ln for ln in lines if ln.startswith("it2_k1 "))
    assert row.split()[1] == "5.8123"  # not 5.8123016357421875
    unit_at = {ln.index(ln.split()[2], len(ln.split()[0]) + 1) for ln in lines[1:]}
    points = {ln.index(".") for ln in lines[1:] if "." in ln.split()[1]}
    assert len(unit_at) == 1 and len(points) == 1  # units in one column, decimal points too


def test_set_physical_values_changes_them_at_one_tick_and_verifies(fw, capsys) -> None:
    firmware, bus = fw
    assert main(["gains", "set", "ilc_m0=50", "ilc_m1=50", "pid_kp=120.5", "u_max=11.5", *bus]) == 0
    out = capsys.readouterr().out
    assert "ilc_m0: 60 -> 50 V/m (verified)" in out
    assert "u_max: 12 -> 11.5 V (verified)" in out
    active = firmware.cal.active()
    assert (active.ilc_m0_q16, active.pid_kp_q16, active.u_max_mv) == (
        50 * Q16,
        round(120.5 * Q16),
        11500,
    )


def test_set_raw_values(fw) -> None:
    firmware, bus = fw
    assert main(["gains", "set", "--raw", "pid_ki_q16=0x140000", "reenable_frames=12", *bus]) == 0
    assert firmware.cal.active().pid_ki_q16 == 0x140000
    assert firmware.cal.active().reenable_frames == 12


def test_rejection_is_one_line_naming_parameter_and_rule(fw, capsys) -> None:
    firmware, bus = fw
    assert main(["gains", "set", "ilc_m0=0", "pid_kp=1", *bus]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("error: firmware rejected the set: ilc_m0 = 0 V/m")
    assert "rho(I - MP)" in err
    assert firmware.cal.active() == Params()  # pid_kp not applied either


def test_a_learning_gain_that_diverges_at_dc_is_taken_with_a_warning(fw, capsys) -> None:
    # issue 12 found lilc_lp = 2000 V/m accepted and the learning diverging (124 mm): the
    # firmware takes the set (eq. 58's gains are shared and may be tuned for eq. 58 alone),
    # but the learning ILC will not learn with it, and the host says so
    firmware, bus = fw
    assert main(["gains", "set", "lilc_lp=2000", *bus]) == 0
    err = capsys.readouterr().err.strip()
    assert err == (
        "warning: the learning ILC will not learn with lilc_lp = 2000 V/m: it would "
        "diverge at DC (needs 0 <= Lp / C(1) < 2, got 4.17; the eq. 58 feedback's DC gain "
        "C(1) = (m0 + m1) / alpha = 480 V/m, so Lp < 960 V/m)"
    )
    assert firmware.cal.active().lilc_lp_q16 == 2000 << 16
    assert not learning_dc_ok(firmware.cal.active())
    assert main(["gains", "set", "lilc_lp=900", *bus]) == 0
    assert capsys.readouterr().err == "" and learning_dc_ok(firmware.cal.active())


def test_bad_input_is_refused_before_the_bus_is_touched(fw, capsys) -> None:
    firmware, bus = fw
    for args, text in (
        (["nosuch=1"], "unknown parameter 'nosuch'"),
        (["ilc_m0"], "expected NAME=VALUE"),
        (["ilc_m0=abc"], "is not a number"),
        (["fb_timeout_periods=2.5"], "not a whole number"),
    ):
        assert main(["gains", "set", *args, *bus]) == 2
        assert text in capsys.readouterr().err
    assert firmware.adapter.frames_in == 0


@pytest.mark.slow
def test_save_then_load_restores_a_set(fw, tmp_path, capsys) -> None:
    firmware, bus = fw
    path = tmp_path / "gains.json"
    assert main(["gains", "set", "pid_kd=2", "ilc_alpha=0.5", *bus]) == 0
    assert main(["gains", "save", str(path), *bus]) == 0
    saved = json.loads(path.read_text())
    assert saved["params"]["pid_kd_q16"] == {"raw": 2 * Q16, "value": 2, "unit": "V*s/m"}
    assert main(["gains", "set", "pid_kd=3", *bus]) == 0
    assert main(["gains", "load", str(path), *bus]) == 0
    assert firmware.cal.active().pid_kd_q16 == 2 * Q16
    assert firmware.cal.active().ilc_alpha_q16 == Q16 // 2


def test_load_rejects_a_file_with_an_unknown_parameter(fw, tmp_path, capsys) -> None:
    firmware, bus = fw
    path = tmp_path / "bad.json"
    path.write_text(
        json.dumps({"format": "pneubench-gains", "version": 1, "params": {"kp": {"raw": 1}}})
    )
    assert main(["gains", "load", str(path), *bus]) == 2
    assert "unknown parameter 'kp'" in capsys.readouterr().err


def test_no_firmware_on_the_bus_is_a_one_line_timeout(capsys) -> None:
    bus = ["--interface", "virtual", "--channel", "gains-cli-empty", "--timeout", "0.05"]
    assert main(["gains", "get", *bus]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: CONNECT: no response from the firmware")


def test_the_help_shows_the_range_the_firmware_accepts_and_why(capsys) -> None:
    """ilc_m0's table range is 0 .. 20000 V/m, but the commit refuses anything above the
    saturation bound u_max / 0.2 m (60 V/m at 12 V): the help shows that range, and why."""
    with pytest.raises(SystemExit):
        main(["gains", "set", "--help"])
    out = capsys.readouterr().out
    row = next(ln for ln in out.splitlines() if ln.split()[:1] == ["ilc_m0"])
    assert row.split()[2:5] == ["> 0", "..", "60"] or row.split()[2:6] == [">", "0", "..", "60"]
    assert "20000" not in row
    assert "saturation bound |gain| <= u_max / 0.2 m = 60 V/m at u_max = 12 V" in out
