"""``pneubench design`` (eqs. 55-57, Fig. 10) and its agreement with the firmware's commit check."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model.calibration import Rule, validate
from firmware_model.params import PARAM_BY_NAME, Q16_ONE, Params
from host.commands.cli import main
from host.design import ilc as design
from tests.helpers.hyp import light


@pytest.mark.slow
def test_paper_gains_give_rho_0994_and_sigma_05_with_eq53(tmp_path: Path) -> None:
    assert main(["design", "--out", str(tmp_path), "--quiet"]) == 0
    doc = json.loads((tmp_path / "design.json").read_text())
    assert round(doc["rho"], 3) == 0.994
    assert round(doc["sigma"], 3) == 0.5
    assert round(doc["sigma_frobenius_as_printed"], 3) == 0.703  # eq. 57's printed formula
    assert doc["firmware"]["accepted"] and doc["warnings"] == []
    assert doc["m1_sigma_interval"][0] < -60 and doc["m1_sigma_interval"][1] > 60
    assert (tmp_path / "sigma.png").read_bytes()[:4] == b"\x89PNG"


def test_lifted_plant_is_eq55() -> None:
    p = design.lifted(design.eq53_model(), 4)
    assert p[0, 0] == pytest.approx(9.95e-5) and p[1, 0] == pytest.approx(0.99 * 9.95e-5)
    assert p[3, 0] == pytest.approx(0.99**3 * 9.95e-5) and p[0, 1] == 0.0


def test_eq53_through_the_zero_order_hold_is_what_eq55_rounds() -> None:
    m = design.model_from_tf("eq53", [0.01], [1.0, 1.0])
    assert m.p1 == pytest.approx(0.01 * (1 - math.exp(-0.01)), rel=1e-9)
    assert m.p2 / m.p1 == pytest.approx(math.exp(-0.01), rel=1e-9)


def test_m1_interval_ends_where_sigma_is_one() -> None:
    model = design.eq53_model()
    lo, hi = design.m1_interval(60.0, model)
    for m1 in (lo, hi):
        assert design.sigma(60.0, m1, model.p1, model.p2) == pytest.approx(1.0, abs=1e-9)
    a = 1 - 60.0 * model.p1  # closed form: |b| = (4 - a^2) / 2 at the ends
    assert (hi * model.p1 + 60.0 * model.p2) == pytest.approx((4 - a * a) / 2, rel=1e-9)


def test_gains_that_break_a_condition_warn_and_exit_1(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert main(["design", "--m0", "80", "--m1", "-70", "--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "warning: saturation bound" in out and "REFUSES" in out


def test_design_from_an_identified_model(tmp_path: Path) -> None:
    doc = {
        "format": "pneubench-identify",
        "amplitudes": [
            {"amplitude_v": 3.0, "fits": {"integrator_lag": {"num": [0.02], "den": [0.05, 1, 0]}}}
        ],
    }
    src = tmp_path / "identify.json"
    src.write_text(json.dumps(doc))
    assert main(["design", "--from", str(src), "--out", str(tmp_path), "--quiet"]) in (0, 1)
    got = json.loads((tmp_path / "design.json").read_text())
    t, tau = 0.01, 0.05
    p1 = 0.02 * (t - tau * (1 - math.exp(-t / tau)))  # ZOH of K / (s (tau s + 1)): h1
    assert got["model"]["p1_m_per_v"] == pytest.approx(p1, rel=1e-9)
    assert got["firmware"]["accepted"]  # the firmware checks eq. 53, whatever the model


def test_bad_input_is_one_line(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert main(["design", "--n", "1", "--out", str(tmp_path / "d")]) == 2
    assert capsys.readouterr().err.startswith("error: --n")
    (tmp_path / "bad.json").write_text("{}")
    assert main(["design", "--from", str(tmp_path / "bad.json"), "--out", str(tmp_path)]) == 2


ILC_RULES = (Rule.RHO, Rule.SIGMA, Rule.SATURATION)
m0_raw = st.integers(PARAM_BY_NAME["ilc_m0_q16"].min_raw, PARAM_BY_NAME["ilc_m0_q16"].max_raw)
m1_raw = st.integers(PARAM_BY_NAME["ilc_m1_q16"].min_raw, PARAM_BY_NAME["ilc_m1_q16"].max_raw)
near = st.integers(-4 * Q16_ONE, 4 * Q16_ONE)


@pytest.mark.slow
@light
@given(
    st.one_of(
        m0_raw,
        near.map(lambda d: 60 * Q16_ONE + d),
        near.map(abs),
        near.map(lambda d: 10050 * Q16_ONE + d),  # eq. 57's 1/P1, where |1 - m0 P1| < 1 is not
    ),
    st.one_of(m1_raw, near.map(lambda d: 60 * Q16_ONE + d), near.map(lambda d: -60 * Q16_ONE + d)),
    st.integers(1, 12000),
)
def test_design_verdict_equals_the_firmware_commit_check(m0: int, m1: int, u_max_mv: int) -> None:
    values = Params(ilc_m0_q16=m0, ilc_m1_q16=m1, u_max_mv=u_max_mv)
    rejection = validate(values)
    if rejection is not None and rejection.rule not in ILC_RULES:
        return  # a table range rule, not eq. 52
    model = design.eq53_model()
    g0, g1 = m0 / Q16_ONE, m1 / Q16_ONE
    c = design.conditions(g0, g1, model, u_max_mv / 1000)
    sat = design.saturation_gain(u_max_mv / 1000)
    edges = (c.rho - 1, g0 * model.p1 - 1, c.sigma - 1, abs(g0) - sat, abs(g1) - sat)
    if min(map(abs, edges)) < 1e-9:
        return  # on a boundary the float and the exact integers may round apart
    assert c.ok == (rejection is None), (c, rejection)
    # rho is the first ILC rule the firmware checks: the two agree on it alone too
    assert c.rho_ok == (rejection is None or rejection.rule != Rule.RHO), (c, rejection)
