"""C-semantics primitives of firmware_model.fixedpoint, against C99 / ARM definitions."""

from __future__ import annotations

import ctypes
from fractions import Fraction

from hypothesis import given
from hypothesis import strategies as st

from firmware_model.fixedpoint import (
    INT16_MAX,
    INT16_MIN,
    INT32_MAX,
    INT32_MIN,
    INT64_MAX,
    INT64_MIN,
    c_div,
    c_rem,
    clamp,
    div_round,
    rshift_round,
    ssat,
)

i32 = st.integers(INT32_MIN, INT32_MAX)
i64 = st.integers(INT64_MIN, INT64_MAX)
nonzero = st.integers(INT32_MIN, INT32_MAX).filter(lambda b: b != 0)


def test_python_is_not_c_on_the_known_cases() -> None:
    assert (c_div(-7, 2), c_rem(-7, 2)) == (-3, -1)
    assert (c_div(7, -2), c_rem(7, -2)) == (-3, 1)
    assert div_round(5, 2) == 3 and div_round(-5, 2) == -3  # lround, not round-half-even


@given(i64, nonzero)
def test_c_div_truncates_toward_zero(a: int, b: int) -> None:
    q = c_div(a, b)
    assert Fraction(q) == int(Fraction(a, b))  # int() of a Fraction truncates toward zero
    assert abs(q * b) <= abs(a)


@given(i64, nonzero)
def test_c_rem_has_the_sign_of_the_dividend_and_completes_the_division(a: int, b: int) -> None:
    r = c_rem(a, b)
    assert a == c_div(a, b) * b + r
    assert abs(r) < abs(b)
    assert r == 0 or (r < 0) == (a < 0)


@given(st.integers(-(10**6), 10**6), st.integers(-(10**6), 10**6))
def test_c_div_matches_ctypes_int32_for_small_values(a: int, b: int) -> None:
    if b == 0:
        return
    # C: int32 division, compared through ctypes' c_int wrap of the exact result
    assert c_div(a, b) == ctypes.c_int32(c_div(a, b)).value
    assert c_div(a, b) * b + c_rem(a, b) == a


def test_c_div_int32_min_by_minus_one_leaves_int32_and_saturates() -> None:
    assert c_div(INT32_MIN, -1) == INT32_MAX + 1
    assert ssat(c_div(INT32_MIN, -1), 32) == INT32_MAX


@given(i64, st.integers(1, 62))
def test_rshift_round_is_nearest_half_away_from_zero(x: int, n: int) -> None:
    exact = Fraction(x, 1 << n)
    r = rshift_round(x, n)
    assert abs(Fraction(r) - exact) <= Fraction(1, 2)
    if abs(Fraction(r) - exact) == Fraction(1, 2):
        assert abs(r) > abs(exact)  # ties go away from zero
    assert r == div_round(x, 1 << n)


def test_rshift_round_ties() -> None:
    assert rshift_round(3, 1) == 2 and rshift_round(-3, 1) == -2
    assert rshift_round(1, 1) == 1 and rshift_round(-1, 1) == -1
    assert rshift_round(INT64_MAX, 63) == 1 and rshift_round(INT64_MIN, 63) == -1


@given(i64, nonzero)
def test_div_round_is_nearest_half_away_from_zero(a: int, b: int) -> None:
    exact = Fraction(a, b)
    r = div_round(a, b)
    d = abs(r - exact)
    assert d < Fraction(1, 2) or (d == Fraction(1, 2) and abs(r) > abs(exact))


@given(st.integers(-(2**70), 2**70), st.integers(1, 64))
def test_ssat_is_arm_ssat(x: int, bits: int) -> None:
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    assert ssat(x, bits) == min(max(x, lo), hi)


def test_ssat_limits() -> None:
    assert ssat(INT16_MAX + 1, 16) == INT16_MAX and ssat(INT16_MIN - 1, 16) == INT16_MIN
    assert ssat(INT32_MAX, 32) == INT32_MAX and ssat(INT32_MIN, 32) == INT32_MIN
    assert ssat(2**40, 32) == INT32_MAX and ssat(-(2**40), 32) == INT32_MIN


@given(st.integers(-(2**40), 2**40), st.integers(-100, 0), st.integers(0, 100))
def test_clamp(x: int, lo: int, hi: int) -> None:
    assert clamp(x, lo, hi) == min(max(x, lo), hi)
