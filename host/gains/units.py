"""Calibration parameter names and units: what a user types, as the firmware stores it.

Names are the parameter table's (:mod:`firmware_model.params`), or their
short form without the format suffix (``ilc_m0`` for ``ilc_m0_q16``).
Values are physical in the table's unit; the firmware stores raw integers,
``physical = raw * scale_num / scale_den``, and a physical value becomes the
nearest raw value, half away from zero (the firmware's own rounding rule,
:func:`firmware_model.fixedpoint.div_round`), computed exactly on fractions.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Iterable, Mapping
from fractions import Fraction
from functools import lru_cache

from firmware_model.fixedpoint import div_round
from firmware_model.params import PARAM_BY_NAME, PARAMS, ParamDef, Params
from host.base.errors import InputError

SUFFIXES = ("q16", "mv", "um")
"""Format suffixes a short name leaves out."""
MAX_TEXT = 64
"""Longest text read as a value (the shortest repr of any double is 24 characters)."""
MAX_EXPONENT = 400
"""A decimal exponent beyond this is read through ``float`` (0 or infinite, at once): the
exact fraction of ``1e99999999`` is a number of a hundred million digits, minutes to build."""
_EXPONENT = re.compile(r"[eE]\s*([+-]?\d+)\s*$")


@lru_cache(maxsize=1)
def aliases() -> dict[str, str]:
    """Short names: the table name without its format suffix (``ilc_m0_q16`` -> ``ilc_m0``)."""
    out: dict[str, str] = {}
    for p in PARAMS:
        head, _, tail = p.name.rpartition("_")
        if head and tail in SUFFIXES and head not in PARAM_BY_NAME:
            out[head] = p.name
    return out


def short_name(p: ParamDef) -> str:
    """The name a user types most easily: the short form if there is one."""
    return next((a for a, n in aliases().items() if n == p.name), p.name)


class UnknownParameter(InputError, KeyError):
    """A parameter name the table does not have; the message names the known ones."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


def resolve(name: str) -> ParamDef:
    """The table row for a table name or its short alias; UnknownParameter naming the choices."""
    if name in PARAM_BY_NAME:
        return PARAM_BY_NAME[name]
    alias = aliases().get(name)
    if alias is not None:
        return PARAM_BY_NAME[alias]
    choices = ", ".join(short_name(p) for p in PARAMS)
    raise UnknownParameter(f"unknown parameter {name!r} (known: {choices})")


def physical(p: ParamDef, raw: int) -> Fraction:
    """Exact physical value of a raw value, in ``p.unit``."""
    return Fraction(raw * p.scale_num, p.scale_den)


def decimals(p: ParamDef) -> int:
    """Decimal places that resolve one LSB (Q16.16: 5, millivolts in V: 3, counts: 0)."""
    lsb = Fraction(p.scale_num, p.scale_den)
    d = 0
    while Fraction(1, 10**d) > lsb:
        d += 1
    return d


def format_physical(p: ParamDef, raw: int) -> str:
    """The value rounded to the parameter's resolution: the fewest decimals that parse back
    to the same raw value (``5.8123``, not ``5.8123016357421875``; ``60``, ``0.25``)."""
    x = physical(p, raw)
    if x.denominator == 1:
        return str(x.numerator)
    for d in range(1, decimals(p) + 2):
        text = f"{float(x):.{d}f}"
        if to_raw(p, text) == raw:
            return text.rstrip("0").rstrip(".")
    return repr(float(x))


def to_raw(p: ParamDef, text: str | int | float | Fraction) -> int:
    """Raw value for a physical value in ``p.unit``, nearest LSB (half away from zero).

    Integer-scaled parameters (counts) need a whole number.  Raises
    ValueError with the parameter's name on bad text or a value outside
    the parameter's C type.
    """
    x = text if isinstance(text, Fraction) else _exact(p, str(text).strip())
    scaled = x * p.scale_den / p.scale_num
    if p.scale_num == p.scale_den == 1 and scaled.denominator != 1:
        raise InputError(f"{short_name(p)}: {text} is not a whole number of {p.unit}")
    raw = div_round(scaled.numerator, scaled.denominator)
    if not fits(p, raw):
        raise InputError(f"{short_name(p)}: {text} {p.unit} does not fit {p.ctype}")
    return raw


def _exact(p: ParamDef, text: str) -> Fraction:
    """The exact value of a number's text, at a cost bounded whatever its spelling."""
    if len(text) > MAX_TEXT:
        raise InputError(f"{short_name(p)}: a value of {len(text)} characters is not a number")
    exponent = _EXPONENT.search(text)
    try:
        if exponent is None or abs(int(exponent.group(1))) <= MAX_EXPONENT:
            return Fraction(text)
        x = float(text)  # 0, or beyond any C type
    except (ValueError, ZeroDivisionError):
        raise InputError(f"{short_name(p)}: {text!r} is not a number") from None
    if not math.isfinite(x):
        raise InputError(f"{short_name(p)}: {text} {p.unit} does not fit {p.ctype}")
    return Fraction(x)


def fits(p: ParamDef, raw: int) -> bool:
    """Whether ``raw`` fits the parameter's C type (its table range is the firmware's check)."""
    try:
        struct.pack(p.fmt, raw)
    except struct.error:
        return False
    return True


def check_raw(p: ParamDef, raw: int) -> int:
    """``raw`` if it fits the parameter's C type, else ValueError naming both."""
    if not fits(p, raw):
        raise InputError(f"{short_name(p)}: raw value {raw} does not fit {p.ctype}")
    return raw


def parse_assignments(items: Iterable[str], *, raw: bool = False) -> dict[str, int]:
    """``["ilc_m0=60", "u_max=10"]`` -> ``{"ilc_m0_q16": 3932160, "u_max_mv": 10000}``.

    Values are physical in the table's unit unless ``raw`` (then integers,
    decimal or 0x hex).
    """
    out: dict[str, int] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise InputError(f"expected NAME=VALUE, got {item!r}")
        p = resolve(name.strip())
        if raw:
            try:
                v = int(value.strip(), 0)
            except ValueError:
                raise InputError(
                    f"{short_name(p)}: raw value {value!r} is not an integer"
                ) from None
            check_raw(p, v)
        else:
            v = to_raw(p, value)
        out[p.name] = v
    return out


def merged(base: Params, changes: Mapping[str, int]) -> Params:
    """``base`` with raw ``changes`` (table names or short names) applied."""
    values = base.as_dict()
    for name, v in changes.items():
        values[resolve(name).name] = int(v)
    return Params(**values)


def range_text(p: ParamDef) -> str:
    """The table range in physical units, ``0 .. 20000 V/m``."""
    unit = f" {p.unit}" if p.unit else ""
    return f"{format_physical(p, p.min_raw)} .. {format_physical(p, p.max_raw)}{unit}"


def to_raw_in_range(p: ParamDef, text: str) -> int:
    """The raw value of ``text`` if it is a number inside the table's range, else InputError
    with the range (a tool that checks before it sends: the firmware checks again)."""
    try:
        raw = to_raw(p, text)
    except InputError as exc:
        raise InputError(f"{exc} (range {range_text(p)})") from None
    if not p.min_raw <= raw <= p.max_raw:
        unit = f" {p.unit}" if p.unit else ""
        raise InputError(
            f"{short_name(p)}: {str(text).strip()}{unit} is outside its range {range_text(p)}"
        )
    return raw
