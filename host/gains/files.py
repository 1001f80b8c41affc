"""The saved-set file of ``pneubench gains save`` / ``gains load``: JSON, raw values authoritative.

Format (version 1)::

    {"format": "pneubench-gains", "version": 1, "layout_id": "0x1234ABCD",
     "params": {"ilc_m0_q16": {"raw": 3932160, "value": 60, "unit": "V/m"}, ...}}

``raw`` is what is pushed; ``value`` (a JSON number, the exact physical value
as an integer where it is one, else the double nearest it) and ``unit`` are
for people and for other tools.  The file
is written atomically (a crash leaves the old file or the new one).
"""

from __future__ import annotations

import json
import os
from fractions import Fraction
from pathlib import Path
from typing import TypedDict

from firmware_model.nvm import layout_id
from firmware_model.params import PARAM_BY_NAME, PARAMS, Params
from host.base.errors import InputError
from host.base.jsonfile import FileTooLarge, read_bounded, write_json
from host.gains.units import check_raw, physical

SAVE_FORMAT = "pneubench-gains"
SAVE_VERSION = 1
MAX_FILE_BYTES = 1 << 20
"""Largest saved set read (a saved set is about 3 KB)."""


class SavedValue(TypedDict):
    """One parameter of a saved set: its raw value, the physical value and the unit."""

    raw: int
    value: int | float
    unit: str


class SavedSet(TypedDict):
    """A saved set (``pneubench gains save``, ``best-gains.json``)."""

    format: str
    version: int
    layout_id: str
    params: dict[str, SavedValue]


def to_json(values: Params) -> SavedSet:
    """A saved set: raw values (exact) with the physical value and unit beside them."""
    return {
        "format": SAVE_FORMAT,
        "version": SAVE_VERSION,
        "layout_id": f"0x{layout_id():08X}",
        "params": {
            p.name: {
                "raw": getattr(values, p.name),
                "value": _number(physical(p, getattr(values, p.name))),
                "unit": p.unit,
            }
            for p in PARAMS
        },
    }


def _number(x: Fraction) -> int | float:
    return x.numerator if x.denominator == 1 else float(x)


def save(path: str | os.PathLike[str], values: Params) -> None:
    """Write ``values`` to ``path`` (atomically)."""
    write_json(Path(path), to_json(values))


def load(path: str | os.PathLike[str]) -> dict[str, int]:
    """Raw values by table name from a saved file (the raw field is authoritative).

    Every value is checked against its C type here, before any bus is opened
    (the firmware checks the table's ranges when it validates the commit).
    """
    try:
        data = read_bounded(Path(path), MAX_FILE_BYTES)
    except FileTooLarge as exc:
        raise InputError(f"{exc}: not a {SAVE_FORMAT} file") from None
    return loads(data, source=str(path))


def loads(data: bytes, *, source: str = "<gains>") -> dict[str, int]:
    """:func:`load` of a file's bytes (ValueError naming ``source``)."""
    path = source
    try:
        doc = json.loads(data.decode("utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not JSON (not UTF-8 text)") from None
    except RecursionError:
        raise InputError(f"{path}: not a {SAVE_FORMAT} file (nested too deeply)") from None
    if not isinstance(doc, dict) or doc.get("format") != SAVE_FORMAT:
        raise InputError(f"{path}: not a {SAVE_FORMAT} file")
    if doc.get("version") != SAVE_VERSION:
        raise InputError(f"{path}: unsupported version {doc.get('version')!r}")
    params = doc.get("params")
    if not isinstance(params, dict):
        raise InputError(f"{path}: no 'params' object")
    out: dict[str, int] = {}
    for name, entry in params.items():
        if name not in PARAM_BY_NAME:
            raise InputError(f"{path}: unknown parameter {name!r}")
        raw = entry.get("raw") if isinstance(entry, dict) else None
        if not isinstance(raw, int) or isinstance(raw, bool):
            raise InputError(f"{path}: {name} has no integer 'raw' value")
        try:
            out[name] = check_raw(PARAM_BY_NAME[name], raw)
        except ValueError as exc:
            raise InputError(f"{path}: {exc}") from None
    return out
