"""Gains as a user reads them: one name each, values at their resolution, the accepted range."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from firmware_model.calibration import validate
from firmware_model.params import PARAMS, Params
from host.gains.rules import accepted_range
from host.gains.units import decimals, format_physical, resolve, short_name, to_raw


@given(st.data())
def test_a_shown_value_is_rounded_yet_parses_back_to_the_same_raw_value(data) -> None:  # noqa: ANN001
    p = data.draw(st.sampled_from(PARAMS))
    raw = data.draw(st.integers(p.min_raw, p.max_raw))
    text = format_physical(p, raw)
    assert to_raw(p, text) == raw
    assert len(text.partition(".")[2]) <= decimals(p) + 1


def test_every_parameter_has_one_name_that_resolves_to_it() -> None:
    for p in PARAMS:
        assert resolve(short_name(p)) is p


def test_the_accepted_range_is_what_the_firmware_commits() -> None:
    for name in ("ilc_m0", "ilc_m1"):
        p = resolve(name)
        lo, hi, why = accepted_range(p)
        assert "saturation bound" in why

        def with_(raw: int, name: str = p.name) -> Params:
            return Params(**{**Params().as_dict(), name: raw})

        assert validate(with_(hi)) is None and validate(with_(hi + 1)) is not None
        if name == "ilc_m1":
            assert validate(with_(lo)) is None
        assert validate(with_(lo - 1)) is not None
    assert accepted_range(resolve("pid_kp"))[2] == ""
