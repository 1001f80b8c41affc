"""Measured: the PID's internal terms over XCP DAQ, judged as the firmware computes them.

The bus shows only the valve command; the integrator, the law's terms and its output
before the valve are internal.  These tests measure them at the control task's event
(``@pytest.mark.measure``, docs/benchtests.md) and judge them: the same test runs on the
model, the C build and a firmware in its own process, and is skipped with the device's
answer where the device cannot measure.
"""

from __future__ import annotations

import pytest

from host.benchtest.session import BenchSession

STEPS_M = (0.2, 0.0, 0.1)
"""Three setpoint steps, the 0.2 m ones saturating the valve for about 0.2-0.3 s."""
HOLD_S = 3.0
LONGEST_S = 0.5
RUN = 2
"""node_state of RUN (docs/measurement.md's table)."""


@pytest.mark.requirement("FW-CTRL-02")
@pytest.mark.measure("pid_p", "pid_integrator", "pid_d", "law_output", "node_state")
def test_the_pid_terms_and_output_stay_in_their_bounds(bench: BenchSession) -> None:
    gains = bench.measured_gains()  # the set the firmware runs on, read as DAQ started
    i_limit, u_max = gains["pid_i_limit"], gains["u_max"]
    bench.start(setpoint=0.0, controller="PID")
    start = bench.now
    for setpoint in STEPS_M:
        bench.drive(setpoint=setpoint)
        bench.run(HOLD_S)
        bench.note(f"setpoint {setpoint:g} m")
    bench.expect_measured(
        "pid_integrator", "abs<=", i_limit, start_s=start, name="integrator within +-pid_i_limit"
    )
    bench.expect_measured(
        "pid_integrator", "abs>=", i_limit, longest=LONGEST_S, start_s=start,
        name=f"integrator at its clamp at most {LONGEST_S:g} s in a row",
    )  # fmt: skip
    bench.expect_measured(
        "law_output", "abs<=", u_max, start_s=start, name="output before the valve within +-u_max"
    )
    bench.expect_measured(
        "law_output", "abs>=", u_max, longest=LONGEST_S, start_s=start,
        name=f"output saturated at most {LONGEST_S:g} s in a row",
    )  # fmt: skip
    # while the PID runs (RUN), its output is the sum of its terms, saturated: the raw
    # microvolts of one tick each (in SAFE the law does not run and its output is 0)
    p, i, d, u, state = (
        m.between(start, bench.now)
        for m in bench.measured_together("pid_p", "pid_integrator", "pid_d", "law_output",
                                         "node_state")
    )  # fmt: skip
    lim = round(u_max * 1e6)
    off = [
        abs(max(-lim, min(lim, a + b + c)) - out)
        for a, b, c, out, st in zip(p.raw, i.raw, d.raw, u.raw, state.raw, strict=True)
        if st == RUN
    ]
    bench.expect_value("samples with the PID in RUN", len(off), ">", 0, data=(state,))
    if off:  # (none: the check above failed, or was INCONCLUSIVE, and says so)
        bench.expect_value(
            "output = sat(P + I + D) in RUN, largest difference", max(off) * 1e-6, "<=", 0.0,
            unit="V", data=(p, i, d, u, state),
        )  # fmt: skip
