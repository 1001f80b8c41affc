"""Issue 12, finding 9: calibration that passes validation but misbehaves gets a warning.

Probes: pid_kp=10000 limit-cycled at +-12 V most of the time; ilc_alpha=0
oscillated 31 mm peak to peak; max_step=0.0001 sent the node SAFE on a step.
No design condition of the paper bounds these (eq. 57 allows alpha in
[0, 1)), so the firmware still accepts them; `gains set` warns with the
measured reason.  The measurements behind each threshold are re-run here so
the warnings stay true (lock-step, paper-tracking).  The learning ILC's
lilc_lp is issue 16's (its law is being redesigned).
"""

from __future__ import annotations

import math

import pytest

from host.analysis.metrics import decode
from host.analysis.trace import read
from host.bench.lockstep import BenchOptions, run
from host.commands.cli import main
from host.gains.rules import ILC_ALPHA_MIN, PID_KP_LIMIT_CYCLE_V_M, ROD_STEP_MAX_M, advisories
from host.gains.units import parse_assignments
from host.scenarios.scenario import load
from tests.helpers.firmware import TickingFirmware


def test_gains_set_warns_with_the_reason_and_still_pushes(capsys) -> None:
    with TickingFirmware("virtual", "advice-test") as fw:
        args = ["gains", "set", "pid_kp=10000", "ilc_alpha=0", "max_step=0.0001"]
        assert main([*args, "-i", "virtual", "-c", "advice-test"]) == 0
        assert fw.cal.active().pid_kp_q16 == 10000 << 16
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning: ")]
    assert len(warnings) == 3
    assert "pid_kp = 10000 V/m" in warnings[0] and "limit-cycles" in warnings[0]
    assert "ilc_alpha = 0" in warnings[1] and "oscillate" in warnings[1]
    assert "max_step = 0.0001 m" in warnings[2] and "SAFE" in warnings[2]


def test_the_paper_values_get_no_warning() -> None:
    assert advisories(parse_assignments(["pid_kp=100", "ilc_alpha=0.25", "max_step=0.01"])) == []


def _run(tmp_path, controller: str, gains: list[str], duration_s: float | None = None):
    sc = load("paper-tracking", duration_s=duration_s).replace(controller=controller)
    sc = sc.replace(gains={**sc.gains, **parse_assignments(gains)})
    r = run(BenchOptions(scenario=sc, out_dir=tmp_path / "-".join(gains), plots=False))
    return decode(read(r.trace_path)), r.metrics


def _last_hold_peak_to_peak_m(series) -> float:
    y = [v for v in series.position_m[-300:] if not math.isnan(v)]
    return max(y) - min(y)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("controller", "below", "at"),
    [
        ("pid", f"pid_kp={PID_KP_LIMIT_CYCLE_V_M - 100}", f"pid_kp={PID_KP_LIMIT_CYCLE_V_M}"),
        ("ilc", f"ilc_alpha={ILC_ALPHA_MIN}", f"ilc_alpha={ILC_ALPHA_MIN / 2}"),
    ],
)
def test_the_oscillation_thresholds_are_where_the_warnings_say(tmp_path, controller, below, at):
    quiet, _ = _run(tmp_path, controller, [below])
    ringing, _ = _run(tmp_path, controller, [at])
    assert _last_hold_peak_to_peak_m(quiet) < 0.001
    assert _last_hold_peak_to_peak_m(ringing) > 0.005


def test_a_max_step_below_the_rods_speed_sends_the_node_safe(tmp_path) -> None:
    _, ok = _run(tmp_path, "ilc", ["max_step=0.006"], duration_s=5.5)
    _, bad = _run(tmp_path, "ilc", ["max_step=0.005"], duration_s=5.5)
    assert ok["nodes"]["firmware"]["timeouts"] == 0 and not ok["nodes"]["firmware"]["rejected"]
    assert bad["nodes"]["firmware"]["timeouts"] > 0  # entries into SAFE (the host re-arms it)
    assert bad["nodes"]["firmware"]["rejected"]["rate"] > 0
    assert 0.005 < ROD_STEP_MAX_M < 0.006
