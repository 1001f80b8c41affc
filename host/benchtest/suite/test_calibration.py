"""Calibration over XCP: the commit rules, the NVM store, one master at a time.

docs/xcp.md: "The commit (all or nothing, at a tick boundary)", "Persistence (NVM)", "One
master at a time".  Gains are physical, in the parameter table's units.  A refused set
must leave the active set as it was: read back over XCP after the refusal.
"""

from __future__ import annotations

import pytest

from host.benchtest.session import BenchSession

PERIOD_S = 0.01


@pytest.mark.requirement("FW-CAL-01")
@pytest.mark.parametrize("changes", [{"fb_timeout_periods": 0}, {"u_max": 12.5}, {"lilc_lead": 11}])
def test_a_value_outside_its_range_is_refused_and_the_set_kept(
    running: BenchSession, changes: dict[str, float]
) -> None:
    running.gains.expect_refused(changes, rule="RANGE")
    running.expect("FaultFlags", "has", "CAL_REJECTED", within=2 * PERIOD_S)
    running.expect_band("RodPosition", 0.098, 0.102, for_s=0.5, name="control goes on")


@pytest.mark.requirement("FW-CAL-02")
@pytest.mark.parametrize("m0", [0.0, 20000.0], ids=["m0=0", "m0=20000"])
def test_m0_outside_eq52_rho_is_refused(running: BenchSession, m0: float) -> None:
    running.gains.expect_refused({"ilc_m0": m0}, rule="RHO")


@pytest.mark.requirement("FW-CAL-03")
@pytest.mark.parametrize("m1", [20000.0, -20000.0], ids=["m1=20000", "m1=-20000"])
def test_m1_beyond_eq52_sigma_is_refused(running: BenchSession, m1: float) -> None:
    running.gains.expect_refused({"ilc_m1": m1}, rule="SIGMA")


@pytest.mark.requirement("FW-CAL-04")
@pytest.mark.parametrize(
    "changes", [{"ilc_m0": 61.0}, {"ilc_m1": -61.0}, {"u_max": 6.0}], ids=["m0", "m1", "u_max"]
)
def test_gains_that_could_saturate_inside_the_stroke_are_refused(
    running: BenchSession, changes: dict[str, float]
) -> None:
    running.gains.expect_refused(changes, rule="SATURATION")


@pytest.mark.requirement("FW-CAL-05")
def test_a_valid_set_applies_whole_and_clears_the_rejection(running: BenchSession) -> None:
    running.gains.expect_refused({"ilc_m0": 61.0}, rule="SATURATION")
    running.expect("FaultFlags", "has", "CAL_REJECTED", within=2 * PERIOD_S)
    running.gains.expect_applied({"ilc_m0": 50.0, "ilc_m1": 50.0, "ilc_alpha": 0.25})
    active = running.gains.read()
    running.expect_value("ilc_m0 read back", active["ilc_m0"], "==", 50.0, unit="V/m")
    running.expect_value("ilc_m1 read back", active["ilc_m1"], "==", 50.0, unit="V/m")
    running.expect("FaultFlags", "lacks", "CAL_REJECTED", within=2 * PERIOD_S)
    running.expect_band("RodPosition", 0.098, 0.102, for_s=1.0, name="control goes on")


@pytest.mark.requirement("FW-NVM-01")
def test_a_stored_set_survives_a_reboot(running: BenchSession) -> None:
    running.gains.push({"ilc_m0": 50.0, "pid_kp": 120.0}, store=True)
    running.reboot()
    running.expect("NodeState", "==", "READY", within=0.05, name="boots and sees feedback")
    active = running.gains.read()
    running.expect_value("ilc_m0 after the reboot", active["ilc_m0"], "==", 50.0, unit="V/m")
    running.expect_value("pid_kp after the reboot", active["pid_kp"], "==", 120.0, unit="V/m")
    running.expect_always("FaultFlags", "lacks", "NVM_DEFAULTS", for_s=0.1)
    running.drive(enable=False)
    running.run(PERIOD_S)
    running.start(setpoint=0.1)


@pytest.mark.requirement("FW-NVM-02")
def test_a_corrupt_image_boots_the_defaults_and_says_so(running: BenchSession) -> None:
    running.gains.push({"ilc_m0": 50.0}, store=True)
    image = running.nvm_file()
    data = bytearray(image.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte of the stored set changed: its CRC-32 fails
    image.write_bytes(bytes(data))
    running.reboot()
    running.expect("FaultFlags", "has", "NVM_DEFAULTS", within=0.05)
    active = running.gains.read()
    running.expect_value("ilc_m0 is the default", active["ilc_m0"], "==", 60.0, unit="V/m")


@pytest.mark.requirement("FW-XCP-01")
def test_a_second_master_gets_no_answer_while_a_session_is_open(running: BenchSession) -> None:
    with running.gains.session() as first:
        running.run(PERIOD_S)  # the session's own answers are on the bus before this
        # another master's CONNECT (0xFF, mode 0), as from a tool on another machine
        running.send("XCP_MASTER", data=bytes([0xFF, 0x00]))
        running.expect_absent("XCP_SLAVE", for_s=0.2, name="no answer to the second CONNECT")
        active = running.during(first.read_active)
    running.expect_value(
        "the first session still reads ilc_m0", active.ilc_m0_q16 / 65536, "==", 60.0, unit="V/m"
    )
