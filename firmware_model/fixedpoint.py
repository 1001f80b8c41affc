"""Integer primitives that mirror C99 and CMSIS-DSP intrinsics.

Every fixed-point operation of the firmware goes through these helpers, so
that the Python model computes exactly what the C on the MCU computes.
Python differs from C in four ways that matter here, and each helper pins
the C behaviour down:

* ``//`` floors, C's ``/`` truncates toward zero  -> :func:`c_div`
* ``%`` takes the sign of the divisor, C's ``%`` that of the dividend -> :func:`c_rem`
* ``round()`` rounds half to even, C's ``lround`` half away from zero -> :func:`rshift_round`,
  :func:`div_round`
* Python ints never wrap or saturate -> :func:`ssat` (the firmware saturates; it never
  relies on wrap-around)

Pure: standard library only, integers only.
"""

from __future__ import annotations

INT16_MIN = -0x8000
INT16_MAX = 0x7FFF
INT32_MIN = -0x8000_0000
INT32_MAX = 0x7FFF_FFFF
INT64_MIN = -0x8000_0000_0000_0000
INT64_MAX = 0x7FFF_FFFF_FFFF_FFFF


def ssat(x: int, bits: int) -> int:
    """Saturate ``x`` to a signed ``bits``-bit integer, as ARM ``__SSAT(x, bits)``.

    Scaling and overflow: none / saturates to [-2**(bits-1), 2**(bits-1) - 1].
    ``bits`` must be in 1..64.
    """
    hi = (1 << (bits - 1)) - 1
    if x > hi:
        return hi
    lo = -hi - 1
    if x < lo:
        return lo
    return x


def clamp(x: int, lo: int, hi: int) -> int:
    """Clamp ``x`` to [lo, hi] (``lo <= hi``), as a C ``x < lo ? lo : x > hi ? hi : x``."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


def c_div(a: int, b: int) -> int:
    """C99 integer division ``a / b``: the quotient truncated toward zero.

    Scaling and overflow: none.  ``b == 0`` raises ZeroDivisionError (undefined in C).
    ``c_div(INT32_MIN, -1)`` returns 2**31, which overflows int32 in C (undefined
    there); callers that could reach it saturate with :func:`ssat`.
    """
    q = abs(a) // abs(b)
    return q if (a < 0) == (b < 0) else -q


def c_rem(a: int, b: int) -> int:
    """C99 remainder ``a % b``: sign of the dividend, ``a == c_div(a, b) * b + c_rem(a, b)``."""
    r = abs(a) % abs(b)
    return -r if a < 0 else r


def div_round(a: int, b: int) -> int:
    """``a / b`` rounded to nearest, half away from zero (C ``lround((double)a / b)``).

    Written as C does it in integers, with truncating division:
    ``(a + b / 2) / b`` when ``a`` and ``b`` have the same sign, else
    ``(a - b / 2) / b``.  Exact for every integer pair (no double rounding).
    Scaling and overflow: none in Python; in C the ``+- b / 2`` needs one bit
    of headroom.  ``b == 0`` raises ZeroDivisionError.
    """
    half = c_div(b, 2)
    return c_div(a + half if (a < 0) == (b < 0) else a - half, b)


def rshift_round(x: int, n: int) -> int:
    """Arithmetic right shift by ``n`` bits rounding to nearest, half away from zero.

    Equals ``div_round(x, 2**n)``; in C: ``x >= 0 ? (x + h) >> n : -((-x + h) >> n)``
    with ``h = 1 << (n - 1)``.  ``n >= 1``.  Scaling: divides by 2**n.
    Overflow: none in Python; in C the ``+ h`` needs one bit of headroom in the
    accumulator type, which every caller has (int64 accumulators of < 2**62).
    """
    h = 1 << (n - 1)
    if x >= 0:
        return (x + h) >> n
    return -((h - x) >> n)
