"""Calibration pages: whole-set validation (table ranges, eq. 52, saturation) and the commit."""

from __future__ import annotations

import threading

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model import calibration as calib
from firmware_model.params import CAL_SIZE, PARAM_BY_NAME, PARAMS, Params, pack_image
from tests.helpers.hyp import light

Q16 = 1 << 16


def with_(**raw: int) -> Params:
    return Params(**{**Params().as_dict(), **raw})


def test_paper_defaults_pass_every_rule() -> None:
    assert calib.validate(Params()) is None


def test_paper_gains_sit_exactly_on_the_saturation_bound() -> None:
    # m0 = m1 = 60 V/m and u_max = 12 V: 60 * 0.2 m = 12 V, allowed (<=), one LSB more is not.
    assert calib.validate(with_(ilc_m0_q16=60 * Q16)) is None
    assert calib.validate(with_(ilc_m0_q16=60 * Q16 + 1)) == calib.Rejection(
        "ilc_m0_q16", calib.Rule.SATURATION
    )


def test_saturation_bound_follows_u_max() -> None:
    # u_max = 6 V halves the bound to 30 V/m: the paper's 60 V/m gains no longer fit.
    assert calib.validate(with_(u_max_mv=6000)).rule == calib.Rule.SATURATION
    assert calib.validate(with_(u_max_mv=6000, ilc_m0_q16=30 * Q16, ilc_m1_q16=-30 * Q16)) is None


@pytest.mark.parametrize("p", PARAMS, ids=lambda p: p.name)
def test_each_parameter_one_lsb_outside_its_range_is_rejected_by_name(p) -> None:
    for raw in (p.min_raw - 1, p.max_raw + 1):
        try:
            pack_image(with_(**{p.name: raw}))
        except OverflowError:
            continue  # the C type itself cannot hold it
        assert calib.validate(with_(**{p.name: raw})) == calib.Rejection(p.name, calib.Rule.RANGE)


def test_a_learning_gain_that_diverges_at_dc_is_not_a_commit_rule() -> None:
    # eq. 58's gains are shared with the learning ILC's feedback: a set tuned for eq. 58 is
    # not refused for the learning ILC's sake (it checks the condition itself and does not
    # learn: tests/firmware_model/test_learning.py)
    assert calib.validate(with_(lilc_lp_q16=2000 * Q16)) is None
    assert (
        calib.validate(with_(ilc_m0_q16=15 * Q16, ilc_m1_q16=15 * Q16, ilc_alpha_q16=Q16 // 2))
        is None
    )


def test_m0_zero_gives_rho_one_and_is_rejected() -> None:
    assert calib.validate(with_(ilc_m0_q16=0)) == calib.Rejection("ilc_m0_q16", calib.Rule.RHO)


def test_m0_beyond_one_over_p1_breaks_eq57s_rho_bound() -> None:
    # m0 = 20000: |1 - 1.99| = 0.99 < 1, but the eigenvalue is negative: eq. 57's 0 <= m0 <= 1/P1
    assert calib.validate(with_(ilc_m0_q16=20000 * Q16, ilc_m1_q16=0)) == calib.Rejection(
        "ilc_m0_q16", calib.Rule.RHO
    )
    assert calib._rho_ok(10050 * Q16) and not calib._rho_ok(10051 * Q16)


def test_large_m0_with_small_m1_breaks_sigma() -> None:
    # m0 = 10000: rho = 1 - 0.995 >= 0, but b = m0*P2 + m1*P1 with m1 = 20000 makes sigma > 1.
    assert calib.validate(with_(ilc_m0_q16=10000 * Q16, ilc_m1_q16=20000 * Q16)) == calib.Rejection(
        "ilc_m1_q16", calib.Rule.SIGMA
    )


def test_large_m0_with_cancelling_m1_passes_eq52_but_not_saturation() -> None:
    # m1 = -m0*P2/P1 = -9900 cancels b: sigma = |a|/2 < 1, then the saturation bound bites.
    assert calib.validate(with_(ilc_m0_q16=10000 * Q16, ilc_m1_q16=-9900 * Q16)) == calib.Rejection(
        "ilc_m0_q16", calib.Rule.SATURATION
    )


@light
@given(
    st.integers(0, PARAM_BY_NAME["ilc_m0_q16"].max_raw),
    st.integers(PARAM_BY_NAME["ilc_m1_q16"].min_raw, PARAM_BY_NAME["ilc_m1_q16"].max_raw),
)
def test_integer_sigma_test_agrees_with_the_singular_value(m0_raw: int, m1_raw: int) -> None:
    import numpy as np

    m0, m1 = m0_raw / Q16, m1_raw / Q16
    p1, p2 = 9.95e-5, 0.99 * 9.95e-5
    x = np.eye(2) - np.array([[m0, 0], [m1, m0]]) @ np.array([[p1, 0], [p2, p1]])
    sigma = np.linalg.svd(x / 2, compute_uv=False)[0]
    if abs(sigma - 1) > 1e-9:  # away from the boundary float and integer must agree
        assert calib._sigma_ok(m0_raw, m1_raw) == (sigma < 1)
    eig = float(np.linalg.eigvals(x)[0].real)  # both eigenvalues are 1 - m0 P1
    if abs(eig) > 1e-9 and abs(eig - 1) > 1e-9:
        assert calib._rho_ok(m0_raw) == (0 <= eig < 1)


def test_paper_sigma_is_one_half() -> None:
    # Eq. 57 text: m0 = m1 = 60 gives rho = 0.994 and sigma = 0.5.
    a = 1 - 60 * 9.95e-5
    b = 60 * 0.99 * 9.95e-5 + 60 * 9.95e-5
    assert round(abs(a), 3) == 0.994
    assert round((abs(b) + (4 * a * a + b * b) ** 0.5) / 4, 3) == 0.5


def test_commit_is_pending_until_the_tick_takes_it() -> None:
    cal = calib.Calibration()
    p = PARAM_BY_NAME["pid_kp_q16"]
    cal.write_working(p.offset, (200 * Q16).to_bytes(4, "little"))
    assert cal.active().pid_kp_q16 == 100 * Q16
    assert cal.request_commit() is None
    assert cal.active().pid_kp_q16 == 100 * Q16  # not before the tick
    new = cal.take_commit()
    assert new is not None and new.pid_kp_q16 == 200 * Q16
    assert cal.active() == new
    assert cal.take_commit() is None


def test_rejected_commit_leaves_active_set_and_sets_fault_bit3() -> None:
    cal = calib.Calibration()
    before = cal.active()
    m0 = PARAM_BY_NAME["ilc_m0_q16"]
    cal.write_working(m0.offset, (0).to_bytes(4, "little"))
    cal.write_working(PARAM_BY_NAME["pid_kp_q16"].offset, (1).to_bytes(4, "little"))
    assert cal.request_commit() == calib.Rejection("ilc_m0_q16", calib.Rule.RHO)
    assert cal.take_commit() is None
    assert cal.active() == before  # none of the set, not even the valid pid_kp change
    assert cal.fault_flags() & calib.FAULT_COMMIT_REJECTED
    cal.reset_working()
    assert cal.request_commit() is None
    assert not cal.fault_flags() & calib.FAULT_COMMIT_REJECTED


def test_rejection_keeps_an_earlier_pending_set() -> None:
    cal = calib.Calibration()
    kp = PARAM_BY_NAME["pid_kp_q16"]
    cal.write_working(kp.offset, (300 * Q16).to_bytes(4, "little"))
    assert cal.request_commit() is None
    cal.write_working(PARAM_BY_NAME["ilc_m0_q16"].offset, (0).to_bytes(4, "little"))
    assert cal.request_commit() is not None
    assert cal.take_commit().pid_kp_q16 == 300 * Q16


def test_repeated_commit_request_is_harmless() -> None:
    cal = calib.Calibration()
    kp = PARAM_BY_NAME["pid_kp_q16"]
    cal.write_working(kp.offset, (300 * Q16).to_bytes(4, "little"))
    assert cal.request_commit() is None
    assert cal.request_commit() is None
    assert cal.take_commit().pid_kp_q16 == 300 * Q16
    assert cal.take_commit() is None


def test_status_block_reports_rule_and_row() -> None:
    cal = calib.Calibration()
    cal.write_working(PARAM_BY_NAME["ilc_m0_q16"].offset, (0).to_bytes(4, "little"))
    cal.request_commit()
    state, rule, index, faults = cal.status_image()[:4]
    assert (state, rule, index) == (
        calib.CommitState.REJECTED,
        calib.Rule.RHO,
        calib.param_index("ilc_m0_q16"),
    )
    assert faults == calib.FAULT_COMMIT_REJECTED


def test_invalid_initial_set_is_refused() -> None:
    with pytest.raises(ValueError, match="ilc_m0_q16"):
        calib.Calibration(with_(ilc_m0_q16=0))


def test_write_outside_the_image_raises() -> None:
    with pytest.raises(IndexError):
        calib.Calibration().write_working(CAL_SIZE - 1, b"\x00\x00")


def test_tick_never_sees_a_mixed_set_while_another_thread_commits() -> None:
    # Writer thread alternates two valid sets A/B (differing in two parameters); every set the
    # tick takes must be exactly A or B.
    cal = calib.Calibration()
    kp, ki = PARAM_BY_NAME["pid_kp_q16"], PARAM_BY_NAME["pid_ki_q16"]
    sets = [(100 * Q16, 10 * Q16), (200 * Q16, 20 * Q16)]
    stop = threading.Event()

    def writer() -> None:
        i = 0
        while not stop.is_set():
            a, b = sets[i % 2]
            cal.write_working(kp.offset, a.to_bytes(4, "little"))
            cal.write_working(ki.offset, b.to_bytes(4, "little"))
            cal.request_commit()
            i += 1

    t = threading.Thread(target=writer)
    t.start()
    try:
        seen = 0
        for _ in range(20000):
            got = cal.take_commit()
            if got is not None:
                assert (got.pid_kp_q16, got.pid_ki_q16) in sets
                seen += 1
            if seen >= 200:
                break
    finally:
        stop.set()
        t.join()
    assert seen > 0
