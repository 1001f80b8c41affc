"""Findings 5 and 6 of issue 12: hostile files and values get one line, never a traceback.

Each case is a probe of the issue (a traceback, a MemoryError, a hang, a
write outside the working directory), run through the CLI as a user would:
exit status 2 and one line ``error: ...`` naming what is wrong, and nothing
changed.
"""

from __future__ import annotations

import os

import pytest

from host.commands.cli import main
from tests.helpers.verdicts import status_of

HOLD = "[[reference]]\nhold = 0.1\nfor_s = 0.05\n"


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    rc = main(args)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


# ---------------------------------------------------------------- report on hostile traces
@pytest.mark.parametrize("stamp", ["inf", "nan", "1000000000000.000000"])
def test_report_on_a_trace_with_a_hostile_timestamp(tmp_path, capsys, stamp) -> None:
    """Probe: OverflowError (inf, nan) and MemoryError (1e12: per-tick arrays over the range)."""
    trace = tmp_path / "t.log"
    trace.write_text(f"(0.000000) can0 100#0000000000000000\n({stamp}) can0 100#0000000000000000\n")
    line = run_cli(["report", str(trace), "--out", str(tmp_path / "r"), "--no-plots"], capsys)
    assert "timestamp" in line
    assert not (tmp_path / "r" / "metrics.json").exists()


# ---------------------------------------------------------------- scenarios
@pytest.mark.slow
@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('name = "x"\ncontroller = ["ilc"]\n' + HOLD, "controller"),  # probe: TypeError
        ('name = "x"\nduration_s = 1e12\n' + HOLD, "duration_s"),  # probe: MemoryError
        ('name = "x"\nduration_s = 1e6\n' + HOLD, "duration_s"),  # probe: accepted, unbounded
        ('name = "x"\n[[reference]]\nhold = 0.1\nfor_s = 1e7\n', "reference[0].for_s"),
        ('name = "x"\nrepeat = 10000\n[[reference]]\nhold = 0.1\nfor_s = 100\n', "repeat"),
        ('name = "x"\ntrial_s = 0.001\n' + HOLD, "trial_s"),  # probe: no field named
        ('name = "../../escape"\n' + HOLD, "name"),  # probe (finding 6): wrote outside
        ('name = "/tmp/abs"\n' + HOLD, "name"),
        ('name = "x"\nx = ' + "[" * 5000 + "]" * 5000 + "\n" + HOLD, "nest"),  # RecursionError
    ],
)
def test_a_hostile_scenario_is_one_line_naming_the_field(tmp_path, capsys, text, field) -> None:
    path = tmp_path / "s.toml"
    path.write_text(text)
    out = tmp_path / "runs"
    line = run_cli(["run", "--scenario", str(path), "--out", str(out), "--quiet"], capsys)
    assert field in line
    assert not out.exists()


def test_a_scenario_name_is_a_plain_name_so_the_default_output_stays_in_runs(
    tmp_path, capsys, monkeypatch
) -> None:
    """Probe (finding 6): name = "../../escape" and an absolute name wrote outside."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text('name = "../../escape"\n' + HOLD)
    run_cli(["run", "--scenario", "s.toml", "--quiet", "--no-plots"], capsys)
    assert not (tmp_path.parent.parent / "escape-ilc").exists()
    assert not (tmp_path / "runs").exists()


def test_a_plant_that_cannot_be_integrated_is_one_line_and_keeps_the_earlier_trace(
    tmp_path, capsys
) -> None:
    """Probe: hard_stop_stiffness_n_m = 1e300 gave a PlantIntegrationError traceback, and the
    failed run replaced an earlier run's trace.blf in the same --out."""
    out = tmp_path / "out"
    good = tmp_path / "good.toml"
    good.write_text('name = "g"\n' + HOLD)
    rc = main(["run", "--scenario", str(good), "--out", str(out), "--quiet", "--no-plots"])
    assert rc == status_of(out / "metrics.json")
    before = (out / "trace.blf").read_bytes()
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "b"\n[plant]\nhard_stop_stiffness_n_m = 1e300\n' + HOLD)
    line = run_cli(["run", "--scenario", str(bad), "--out", str(out), "--quiet"], capsys)
    assert "hard_stop_stiffness_n_m must be <= 1e+10 (a physical range)" in line  # up front
    # within every range, yet too stiff to integrate (a gram of piston, the damping's top):
    # the integrator's step budget ends it at the first periods, in one line
    stiff = 'name = "b"\npayload = [[0.0, 0.0]]\n' + HOLD
    bad.write_text(stiff + "[plant]\nviscous_damping_n_s_m = 1e5\npiston_mass_kg = 1e-3\n")
    line = run_cli(["run", "--scenario", str(bad), "--out", str(out), "--quiet"], capsys)
    assert "plant" in line and "too stiff to integrate" in line
    assert (out / "trace.blf").read_bytes() == before
    partial = out / "trace.partial.blf"
    assert partial.exists() and str(partial) in line


# ---------------------------------------------------------------- gains files and raw values
def test_a_gains_file_nested_100000_deep_is_one_line(tmp_path, capsys) -> None:
    """Probe: RecursionError."""
    path = tmp_path / "g.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    line = run_cli(["gains", "load", str(path), "-i", "virtual", "-c", "nobody"], capsys)
    assert str(path) in line


@pytest.mark.parametrize("value", ["0x80000000", "-2147483649", "99999999999999999999"])
def test_a_raw_value_beyond_its_c_type_is_refused_before_connecting(capsys, value) -> None:
    """Probe: `OverflowError ... does not fit int32` after connecting."""
    line = run_cli(
        ["gains", "set", "--raw", f"pid_kp_q16={value}", "-i", "virtual", "-c", "nobody"], capsys
    )
    # named as pneubench gains and the A2L name it (pid_kp), whichever name was typed
    assert line.startswith("error: pid_kp: raw value") and "int32" in line and "XCP" not in line


def test_a_gains_file_with_a_raw_value_beyond_its_c_type_is_refused(tmp_path, capsys) -> None:
    import json

    path = tmp_path / "g.json"
    doc = {"format": "pneubench-gains", "version": 1, "params": {"u_max_mv": {"raw": 2**40}}}
    path.write_text(json.dumps(doc))
    line = run_cli(["gains", "load", str(path), "-i", "virtual", "-c", "nobody"], capsys)
    assert "u_max: raw value 1099511627776 does not fit int32" in line


# ---------------------------------------------------------------- NVM files
def test_run_nvm_on_a_huge_file_does_not_read_it(tmp_path, capsys) -> None:
    """Probe: a 4 GiB file was read whole before the size check (MemoryError)."""
    from host.nodes.xcp_adapter import load_calibration

    big = tmp_path / "big.nvm"
    with open(big, "wb") as f:
        f.truncate(4 << 30)  # sparse: costs nothing on disk
    cal = load_calibration(big)
    assert cal.fault_flags() & 0x04  # defaults in use, flagged (the documented NVM rule)


def test_run_nvm_on_a_fifo_boots_on_defaults_instead_of_hanging(tmp_path, capsys) -> None:
    """Probe: `run --nvm FIFO` hung on the read.  The NVM rule holds instead: an unreadable
    image gives the defaults and FaultFlags bit 2 (docs/xcp.md, "Persistence")."""
    import json

    fifo = tmp_path / "cal.nvm"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    args = ["run", "--nvm", str(fifo), "--duration", "0.05", "--quiet", "--no-plots"]
    rc = main([*args, "--out", str(out)])
    metrics = json.loads((out / "metrics.json").read_text())
    assert rc == status_of(metrics)
    assert metrics["nodes"]["firmware"]["fault_flags"] & 0x04
